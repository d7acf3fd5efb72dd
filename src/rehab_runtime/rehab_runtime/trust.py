"""Who publishes on the graph's topics: the graph's own publishers against everyone else.

Two views, because this stack gives no publisher identity with a message (rclpy 7.1.6's message info
has no GID, README: trust on the graph):
- the graph API (``get_publishers_info_by_topic``): every publisher on the domain, named by node,
  whether or not it is in the graph's partition (``fastdds.xml``);
- a subscription's matched publishers (``get_publisher_count``): only those whose messages reach it,
  i.e. inside the partition. More than the graph's own there is a stranger whose messages count.
"""
from __future__ import annotations

import os

from . import topics

#: what the graph API reports as the node of an endpoint discovered before its node's information
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"


def qualified(name: str, namespace: str) -> str:
    """``/ns/name`` of a node."""
    return namespace.rstrip("/") + "/" + name


def own_publishers(node, topic: str, mode: str | None = None) -> tuple[str, ...]:
    """The fully qualified names of the graph's own publishers of ``topic`` (relative to ``node``'s
    namespace) in ``mode``: :func:`topics.own_publishers`."""
    return tuple(qualified(n, node.get_namespace()) for n in topics.own_publishers(topic, mode))


#: how :func:`strangers` names an endpoint discovery has shown without its node's name (yet)
NAMELESS = "an endpoint not (yet) named by any ROS node"


def strangers(node, topic: str, unnamed: dict | None = None, now: float = 0.0, grace_s: float = 0.0,
              mode: str | None = None) -> list[str]:
    """Publishers of ``topic`` that are not the graph's own, as the graph API shows them: a node not
    among the graph's publishers of it, a second endpoint of one of them ("a second /aan_controller":
    a copy of a graph node), or an endpoint without a ROS node name. Discovery can show an endpoint before
    its node's name: with ``unnamed`` (endpoint GID → when first seen nameless, kept by the caller) such
    an endpoint counts only once it has stayed nameless for ``grace_s`` (a DDS writer outside ROS
    never gets a name)."""
    own = own_publishers(node, topic, mode)
    seen: dict = {}
    out = []
    for info in node.get_publishers_info_by_topic(node.resolve_topic_name(topic)):
        if info.node_name == UNKNOWN_NODE:
            gid = bytes(info.endpoint_gid).hex()
            if unnamed is not None and now - unnamed.setdefault(gid, now) < grace_s:
                continue
            out.append(f"{NAMELESS}, GID {gid[:24]}")
            continue
        who = qualified(info.node_name, info.node_namespace)
        seen[who] = seen.get(who, 0) + 1
        if who not in own:
            out.append(who)
        elif seen[who] > 1:
            out.append(f"a second {who}")
    return out


#: Fast DDS's vendor id, the first two bytes of every GUID it makes (RTPS 9.3.1.5)
EPROSIMA = b"\x01\x0f"


def participant(gid) -> tuple[int, int] | None:
    """``(host id, low 16 bits of the pid)`` of the process whose participant made the endpoint ``gid``
    (an endpoint GID of the graph API), as Fast DDS lays out its GUID prefix (``GuidUtils``: bytes 2-3
    the host's id, 4-5 the pid's low 16 bits, little endian, 6-7 random); None for another vendor's."""
    raw = bytes(gid)
    if len(raw) < 6 or raw[:2] != EPROSIMA:
        return None
    return raw[2] | raw[3] << 8, raw[4] | raw[5] << 8


def _pids_of(low16: int) -> list[str]:
    """The pids (``/proc`` entries) of this host's processes (in this PID namespace) whose low 16 bits are ``low16``."""
    return [e for e in os.listdir("/proc") if e.isdigit() and int(e) & 0xFFFF == low16]


def pid_alive(low16: int) -> bool:
    """Whether a process of this host (in this PID namespace) has a pid whose low 16 bits are ``low16``."""
    return bool(_pids_of(low16))


def _kinds(node, fq: str, own) -> tuple[list, int]:
    """``([(kind, participant, here)], named)``: each node named ``fq`` that has a ``/rosout`` publisher, with its
    kind (:func:`nodes_by_life`), its participant's ``(host id, pid low 16 bits)`` (None: not Fast DDS's) and
    whether that is this host, and how many nodes named ``fq`` the graph lists in all."""
    infos = node.get_publishers_info_by_topic("/rosout")
    me = os.getpid() & 0xFFFF                  # this process's own participant tells this host's id
    host = next((p[0] for p in map(participant, (i.endpoint_gid for i in infos))
                 if p is not None and p[1] == me), None)
    mine = {pid & 0xFFFF for pid in own}
    out = []
    for p in [participant(i.endpoint_gid) for i in infos if qualified(i.node_name, i.node_namespace) == fq]:
        here = p is not None and host is not None and p[0] == host
        # ours by pid alone: a process of ours in a network namespace (two hosts here) has another host id
        out.append(("ours" if p is not None and p[1] in mine else "ghosts" if here and not pid_alive(p[1]) else "others",
                    p, here))
    total = sum(1 for n, s in node.get_node_names_and_namespaces() if qualified(n, s) == fq)
    return out, total


def nodes_by_life(node, fq: str, own=frozenset()) -> dict:
    """Who the nodes named ``fq`` are, told by each one's ``/rosout`` publisher's GUID (:func:`participant`):
    ``ours`` of the processes ``own`` (pids: by the pid alone, whatever the host id), ``ghosts`` of processes of this host that have
    exited (discovery keeps a SIGKILLed process's participant until its lease ends), ``others`` of any
    other process (a live one here, another host's, another vendor's), ``unknown`` without such an
    endpoint (a node made without rosout, or one whose endpoints discovery has not shown yet)."""
    kinds, total = _kinds(node, fq, own)
    out = {"ours": 0, "ghosts": 0, "others": 0, "unknown": 0}
    for kind, _, _ in kinds:
        out[kind] += 1
    out["unknown"] = max(0, total - len(kinds))
    return out


def others_named(node, fq: str, own=frozenset()) -> str:
    """The nodes named ``fq`` that :func:`nodes_by_life` counts as ``others``, in words (whose process each
    is): said with an impostor, so that a report tells a stranger from a graph cache's stale entry."""
    said = [(f"pid {p[1]} on host id {p[0]:#06x}" + (f": {command_of(p[1])}" if here else "")) if p
            else "a participant of another vendor" for kind, p, here in _kinds(node, fq, own)[0] if kind == "others"]
    return ", ".join(said) or "none now"


def command_of(low16: int, width: int = 120) -> str:
    """The command line of this host's process(es) whose pid's low 16 bits are ``low16`` (shortened to
    ``width`` characters), for a report that names whose a participant is; "gone" if none lives now."""
    said = []
    for pid in _pids_of(low16):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                cmd = f.read().replace(b"\0", b" ").decode(errors="replace").strip() or "?"
        except OSError:
            continue
        said.append(cmd if len(cmd) <= width else cmd[:width - 3] + "...")
    return "; ".join(said) or "gone"


def publishers_of(node, topic: str) -> str:
    """The nodes publishing ``topic`` (relative to ``node``), as the graph API names them, in words."""
    pubs = sorted({qualified(p.node_name, p.node_namespace) if p.node_name != UNKNOWN_NODE else "a publisher not (yet) named by a ROS node"
                   for p in node.get_publishers_info_by_topic(node.resolve_topic_name(topic))})
    return ", ".join(pubs) if pubs else "no publisher"


def beyond_own(matched: int, topic: str, mode: str | None = None) -> int:
    """How many of ``matched`` publishers (matched to a subscription of ``topic``: inside the
    partition, their messages arrive) are beyond the graph's own in ``mode``; 0 when none."""
    return max(0, matched - len(topics.own_publishers(topic, mode)))


def partition_of(profile_path: str) -> str | None:
    """The partition(s) a Fast DDS XML profile puts every default reader and writer in (the
    ``partitions`` property of its default ``data_writer`` and ``data_reader`` profiles, ';'-separated),
    or None when either is missing: the graph is then open to any process on the domain. Raises
    ValueError naming the file if it cannot be read as XML."""
    import xml.etree.ElementTree as ET

    def kind(el) -> str:            # a tag without its XML namespace
        return el.tag.rsplit("}", 1)[-1]
    try:
        root = ET.parse(profile_path).getroot()
    except (OSError, ET.ParseError) as e:
        raise ValueError(f"cannot read the Fast DDS profile {profile_path}: {e}") from None
    found = {}
    for el in root.iter():
        if kind(el) not in ("data_writer", "data_reader", "publisher", "subscriber") \
                or el.get("is_default_profile") != "true":
            continue
        for prop in (p for p in el.iter() if kind(p) == "property"):
            fields = {kind(c): c.text for c in prop}
            if fields.get("name") == "partitions" and fields.get("value"):
                found["writer" if kind(el) in ("data_writer", "publisher") else "reader"] = fields["value"]
    if found.get("writer") and found.get("writer") == found.get("reader"):
        return found["writer"]
    return None

"""rehab_runtime.msgs without DDS: what an input message must be to be used, and why it is not."""
from __future__ import annotations

import math

import pytest
from sensor_msgs.msg import JointState

from aan_core.ticks import OffGrid, TickGrid
from rehab_runtime import msgs

pytestmark = pytest.mark.unit


def test_reject_reasons_name_the_fault():
    names = ("joint1", "joint2")
    st = msgs.stamp_of(3_000_000)
    one = JointState(name=["joint1"], effort=[1.0])
    one.header.stamp = st
    cases = [
        (msgs.joint_state(st, names, effort=(math.nan, 0.0)), "non-finite"),
        (one, r"joint\(s\) \['joint2'\] missing"),
        (msgs.joint_state(st, ("joint1", "wrist"), effort=(1.0, 2.0)), "wrist"),
        (msgs.joint_state(st, names, position=(1.0, 2.0)), "effort has 0 values"),
    ]
    for m, why in cases:
        with pytest.raises(msgs.Rejected, match=why):
            msgs.joint_vector(m, names, "effort")
    # joints in another order are fine: matched by name; other joints (a driver's full list) are ignored
    assert msgs.joint_vector(msgs.joint_state(st, names[::-1], effort=(2.0, 1.0)), names, "effort") == (1.0, 2.0)
    three = JointState(name=["wrist", "joint2", "joint1"], effort=[9.0, 2.0, 1.0])
    assert msgs.joint_vector(three, names, "effort") == (1.0, 2.0)
    with pytest.raises(msgs.Rejected, match="not unique"):
        msgs.joint_vector(JointState(name=["joint1", "joint1", "joint2"], effort=[1.0, 1.0, 2.0]), names, "effort")
    with pytest.raises(msgs.Rejected, match="effort has 2 values for 3 joints"):
        msgs.joint_vector(JointState(name=["wrist", "joint2", "joint1"], effort=[9.0, 2.0]), names, "effort")
    off_grid = msgs.joint_state(st, names, effort=(0.0, 0.0))
    off_grid.header.stamp.nanosec += 1
    with pytest.raises(OffGrid, match="grid"):
        TickGrid(1e-3, 10, 1).tick(msgs.ns_of(off_grid.header.stamp))


def test_the_graphs_fast_dds_profile_puts_it_in_its_partition(tmp_path):
    """The shipped fastdds.xml: every default reader and writer in partition "rehab"; a profile
    without one (or with a writer-only partition) is open; an unreadable one is named."""
    from ament_index_python.packages import get_package_share_directory

    from rehab_runtime import trust
    shipped = f"{get_package_share_directory('rehab_bringup')}/config/fastdds.xml"
    assert trust.partition_of(shipped) == "rehab"
    ns = 'xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"'
    prop = "<propertiesPolicy><properties><property><name>partitions</name><value>p</value></property>" \
           "</properties></propertiesPolicy>"
    writer_only = tmp_path / "w.xml"
    writer_only.write_text(f'<profiles {ns}><data_writer profile_name="w" is_default_profile="true">{prop}'
                           f'</data_writer></profiles>')
    assert trust.partition_of(str(writer_only)) is None
    both = tmp_path / "b.xml"
    both.write_text(f'<profiles {ns}><data_writer profile_name="w" is_default_profile="true">{prop}</data_writer>'
                    f'<data_reader profile_name="r" is_default_profile="true">{prop}</data_reader></profiles>')
    assert trust.partition_of(str(both)) == "p"
    bad = tmp_path / "bad.xml"
    bad.write_text("<profiles")
    with pytest.raises(ValueError, match="bad.xml"):
        trust.partition_of(str(bad))

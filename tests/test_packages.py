"""The packages' contract with a ROS install: every module imports only what its package.xml declares
(so ``colcon build --packages-up-to aan_controller`` brings a controller everything it needs, and
nothing of the bag, bring-up or benchmark packages), and no package reaches into one that depends on it."""
from __future__ import annotations

import ast
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGES = sorted(p.parent.name for p in SRC.glob("*/package.xml"))
# Python modules that are not ROS packages of their own name: the rosdep key that provides them
PYTHON_KEYS = {"numpy": "python3-numpy", "scipy": "python3-scipy", "yaml": "python3-yaml",
               "matplotlib": "python3-matplotlib", "mcap": "python3-mcap", "mcap_ros2": "python3-mcap-ros2-support",
               "foxglove": "python3-foxglove-sdk-pip", "websockets": "python3-websockets",
               "dask": "python3-dask", "distributed": "python3-distributed"}


def exec_depends(pkg: str) -> set[str]:
    root = ET.parse(SRC / pkg / "package.xml").getroot()
    return {e.text.strip() for tag in ("exec_depend", "depend") for e in root.iter(tag)}


def imported_modules(pkg: str) -> dict[str, set[str]]:
    """``{top-level module: {files importing it}}`` of the package's own modules (its tests excluded)."""
    out: dict[str, set[str]] = {}
    for path in (SRC / pkg / pkg).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                out.setdefault(name.split(".")[0], set()).add(str(path.relative_to(SRC)))
    return out


@pytest.mark.parametrize("pkg", PACKAGES)
def test_every_import_is_declared_in_package_xml(pkg):
    declared = exec_depends(pkg)
    missing = {}
    for module, files in imported_modules(pkg).items():
        if module in sys.stdlib_module_names or module in ("__future__", pkg):
            continue
        key = PYTHON_KEYS.get(module, module)
        if key not in declared:
            missing[key] = sorted(files)
    assert not missing, f"{pkg}/package.xml does not declare {missing}"


def test_the_runtime_and_the_nodes_need_no_bag_bringup_or_benchmark_package():
    """What a deployed node depends on, transitively: the core, the runtime and the interface package only."""
    def closure(pkg, seen=None):
        seen = set() if seen is None else seen
        for dep in exec_depends(pkg) & set(PACKAGES):
            if dep not in seen:
                seen.add(dep)
                closure(dep, seen)
        return seen
    for pkg in ("rehab_runtime", "robot_sim_node", "aan_controller", "patient_emulator"):
        assert closure(pkg) <= {"aan_core", "rehab_runtime", "rehab_interfaces"}, (pkg, closure(pkg))
    assert closure("aan_core") == set()


def test_a_node_process_loads_no_bag_bringup_benchmark_or_plotting_code():
    """What a deployed node's process imports (a fresh interpreter): none of the packages it does not
    depend on, and neither MCAP (only a replayed patient reads it) nor matplotlib."""
    code = ("import sys\n"
            "import aan_controller.controller_node, aan_controller.observer_node\n"
            "import robot_sim_node.robot_sim, patient_emulator.patient_node\n"
            "print(sorted({m.split('.')[0] for m in sys.modules}))")
    loaded = set(ast.literal_eval(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                                 check=True, timeout=60).stdout))
    assert not loaded & {"rehab_bag", "rehab_bringup", "rehab_bench", "mcap", "mcap_ros2", "matplotlib"}
    assert {"aan_core", "rehab_runtime", "rclpy"} <= loaded


@pytest.mark.parametrize("pkg", ["rehab_bench", "rehab_cli", "rehab_bag", "rehab_bringup"])
def test_every_module_of_the_tools_imports(pkg):
    """Each module of the tool packages imports in a fresh interpreter (perf view, robots and cohort
    once imported a module renamed away, and nothing ran them)."""
    names = sorted(p.stem for p in (SRC / pkg / pkg).glob("*.py") if p.stem != "__init__")
    code = "import importlib, sys\n" + "".join(f"importlib.import_module('{pkg}.{n}')\n" for n in names)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]

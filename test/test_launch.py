"""The launch files cannot run here (no launch/launch_ros on PyPI): compile them, and check that
what they reference exists."""

import py_compile

from ros_helpers import REPO


def test_launch_files_compile_and_reference_shipped_files():
    files = sorted((REPO / "launch").glob("*.launch.py"))
    assert {f.name for f in files} >= {"navigator.launch.py", "sim_demo.launch.py"}
    for f in files:
        py_compile.compile(str(f), doraise=True)
        text = f.read_text()
        for name in ("navigator.yaml", "mavlink_bridge.yaml", "sim_bridge.yaml"):
            if name in text:
                assert (REPO / "config" / name).exists(), f"{f.name} uses a missing {name}"
        assert 'executable="navigator"' in text

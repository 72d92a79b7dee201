"""cyclonedds is an optional extra: without it, ``import ddsio`` fails with one line naming the install."""

from __future__ import annotations

import subprocess
import sys

_BLOCK_CYCLONEDDS = r"""
import importlib.abc, sys

class Missing(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name == "cyclonedds" or name.startswith("cyclonedds."):
            raise ModuleNotFoundError(f"No module named {name!r}")
        return None

sys.meta_path.insert(0, Missing())
try:
    import ddsio
except ImportError as exc:
    print(str(exc))
else:
    print("imported")
"""


def test_import_without_cyclonedds_names_the_extra():
    result = subprocess.run([sys.executable, "-c", _BLOCK_CYCLONEDDS], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines == ["ddsio needs the optional cyclonedds package, which the base install leaves out: "
                     "pip install 'adaptive-allocation-companion[dds]'"]

"""Imports point one way (README "What is in the box"; issue 8 item 1).

``mixers``, ``mavio`` and ``ddsio`` import none of each other nor the rest (``ddsio`` is the DDS
twin of ``mavio``, shared by the companion's px4-dds output and the stub's PX4 DDS personality);
``companion`` never imports ``sitl_stub`` (it starts the stub as a separate process); replay never
imports the service. cyclonedds is the optional extra ``dds``: only ``ddsio`` and the stub's
``sitl_stub.px4`` load it on import, so the base install runs everything else without it.
Each module is imported alone in a fresh interpreter and ``sys.modules`` is read afterwards, so a
forbidden import anywhere down the chain (not only in the module's own import lines) is caught.

One interpreter per module is ~0.4 s of numpy/scipy/pymavlink start-up each; instead one fresh
interpreter imports those third-party libraries (they decide nothing here), then forks a child
per module of ours, so each child starts with none of our packages loaded.
"""

from __future__ import annotations

import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("mixers", "mavio", "ddsio", "companion", "sitl_stub")
OPTIONAL = ("cyclonedds",)  # third-party, watched too: the `dds` extra

# (importer prefix, forbidden prefixes)
RULES = [
    ("mixers", ("mavio", "ddsio", "companion", "sitl_stub")),
    ("mavio", ("mixers", "ddsio", "companion", "sitl_stub")),
    ("ddsio", ("mixers", "mavio", "companion", "sitl_stub")),
    ("companion", ("sitl_stub",)),
    ("companion.replay", ("companion.service",)),
]

_CHILD = r"""
import importlib, json, os, sys
import numpy, scipy.linalg, scipy.optimize, scipy.signal, yaml, pymavlink.mavutil, pymavlink.dialects.v20.ardupilotmega
ours = {packages!r}
watched = set(ours) | set({optional!r})
assert not [m for m in sys.modules if m.split(".")[0] in watched], "parent already holds watched modules"
result = {{}}
for name in {modules!r}:
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(read)
        importlib.import_module(name)
        loaded = sorted(m for m in sys.modules if m.split(".")[0] in watched)
        os.write(write, json.dumps(loaded).encode())
        os._exit(0)
    os.close(write)
    with os.fdopen(read, "rb") as pipe:
        data = pipe.read()
    _, status = os.waitpid(pid, 0)
    if status != 0:
        raise SystemExit(f"importing {{name}} failed (status {{status}})")
    result[name] = json.loads(data)
print(json.dumps(result))
"""


def our_modules() -> list[str]:
    """Every module of the four packages, found on disk (new modules are checked without a list)."""
    names = []
    for package in PACKAGES:
        names.append(package)
        path = [str(REPO / package)]
        names += [info.name for info in pkgutil.walk_packages(path, prefix=f"{package}.")
                  if not info.name.endswith("__main__")]
    return sorted(names)


@pytest.fixture(scope="module")
def loaded_by() -> dict[str, list[str]]:
    if not hasattr(__import__("os"), "fork"):
        pytest.skip("needs os.fork")
    code = _CHILD.format(packages=PACKAGES, optional=OPTIONAL, modules=our_modules())
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                            cwd=REPO, check=False)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def test_every_package_is_walked(loaded_by):
    # A typo in PACKAGES or a broken walk would make every rule pass vacuously.
    for expected in ("mixers.plants.rigid_body", "mavio.codec", "ddsio.participant", "companion.replay",
                     "companion.service", "sitl_stub.vehicle", "sitl_stub.px4.peer"):
        assert expected in loaded_by


@pytest.mark.parametrize(("importer", "forbidden"), RULES, ids=[r[0] for r in RULES])
def test_imports_point_one_way(loaded_by, importer, forbidden):
    offenders = {
        module: [m for m in loaded if m.startswith(forbidden)]
        for module, loaded in loaded_by.items()
        if module == importer or module.startswith(importer + ".")
    }
    assert offenders, f"no module under {importer}"
    offenders = {module: bad for module, bad in offenders.items() if bad}
    assert not offenders, f"{importer} must not import {forbidden}: {offenders}"


def test_the_rules_catch_an_arrow(loaded_by):
    """The check sees real imports: the stub's vehicle loads mixers and mavio (allowed there)."""
    assert any(m.startswith("mixers") for m in loaded_by["sitl_stub.vehicle"])
    assert any(m.startswith("mavio") for m in loaded_by["sitl_stub.vehicle"])


# Modules that may load cyclonedds on import (the optional `dds` extra): everything else must run
# on the base install, so the companion imports ddsio only once output px4-dds is chosen (its DDS link,
# and the benchmark's PX4 peer, are imported by nothing else on import).
DDS_MODULES = ("ddsio", "sitl_stub.px4", "companion.dds_link", "companion.bench.px4_dds_side")


def test_only_the_dds_modules_load_cyclonedds(loaded_by):
    offenders = sorted(module for module, loaded in loaded_by.items()
                       if "cyclonedds" in loaded and not module.startswith(DDS_MODULES))
    assert not offenders, f"load cyclonedds on import, which the base install lacks: {offenders}"
    assert "cyclonedds" in loaded_by["ddsio"] and "cyclonedds" in loaded_by["sitl_stub.px4.peer"]

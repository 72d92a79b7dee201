"""What ddsio relies on inside cyclonedds beyond its public API, checked on the installed version.

ddsio/_cyclone.py takes raw CDR bytes (``_clayer.ddspy_take``), writes bytes it serialised itself
(``_clayer.ddspy_write``) and deletes entities by calling their finaliser. pyproject.toml admits
only the cyclonedds line these were checked on; this file fails first if a release changes them.
"""

from __future__ import annotations

import asyncio
import gc
from importlib import metadata
from pathlib import Path

from packaging.requirements import Requirement

from ddsio import DdsLink
from ddsio._cyclone import delete_entity, take_raw, write_raw
from ddsio.px4_msgs import ActuatorMotors
from ddsio.qos import COMPANION_READER, COMPANION_WRITER


def test_installed_cyclonedds_is_in_the_pinned_range():
    import tomllib

    pyproject = tomllib.loads((Path(__file__).resolve().parents[2] / "pyproject.toml").read_text())
    (text,) = pyproject["project"]["optional-dependencies"]["dds"]
    required = Requirement(text)
    assert required.name == "cyclonedds"
    assert required.specifier.contains(metadata.version("cyclonedds"))


def test_raw_take_and_write_move_the_exact_bytes(domain_id, loopback):
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    async def main():
        async with DdsLink(domain_id=domain_id, release="1.16", config=loopback) as link:
            dp = link._check_open()
            topic = Topic(dp, "rt/fmu/in/actuator_motors", ActuatorMotors)
            reader = DataReader(dp, topic, qos=COMPANION_READER.reader_qos())
            writer = DataWriter(dp, topic, qos=COMPANION_WRITER.writer_qos())
            payload = ActuatorMotors(timestamp=3, control=[0.5] * 12).serialize(use_version_2=False)
            write_raw(writer, payload)
            for _ in range(200):
                taken = take_raw(reader, 8)
                if taken:
                    break
                await asyncio.sleep(0.01)
            (data, info), = taken
            assert bytes(data) == payload and info.valid_data
            assert take_raw(reader, 8) == []
            delete_entity(writer)
            assert writer._ref not in writer._entities  # deleted now; collecting it later does nothing
            del writer
            gc.collect()

    asyncio.run(main())

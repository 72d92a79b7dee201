"""Fixtures of the autopilot-baseline tests: the hexa-X of docs/baselines.md and rate designs."""

import functools
from pathlib import Path

import numpy as np
import pytest

from mixers.design import Design, make_design
from mixers.fields import load_yaml_mapping
from mixers.geometry import Frame, effectiveness_matrix, frame_from_mapping, load_frame

#: The example hexa-X of the baselines (L = 0.275 m, CT = k_l w_max^2 = 6.5 N, KM = k_d / k_l = 0.05 m),
#: ArduPilot's hexa-X motor list: the frame file examples/example_hexa_x.yaml, as a mapping.
EXAMPLE_HEXA = load_yaml_mapping(Path(__file__).resolve().parents[2] / "examples" / "example_hexa_x.yaml", "frame")
PAPER_A_C = np.array([[-0.5, -2.0, 0.0], [2.0, -0.5, 0.0], [0.0, 0.0, -0.1]])


@pytest.fixture
def example_hexa() -> Frame:
    return frame_from_mapping(dict(EXAMPLE_HEXA))


def rate_design(frame: Frame, rate_hz: float = 400.0) -> Design:
    """The paper's reference model at ``rate_hz`` for ``frame`` (m* takes 0.8 s: one per frame and rate)."""
    return _rate_design(frame.name, frame.inertia_kg_m2.tobytes(), effectiveness_matrix(frame).tobytes(), rate_hz)


@functools.cache
def _rate_design(name: str, inertia: bytes, M: bytes, rate_hz: float) -> Design:
    return make_design(M=np.frombuffer(M).reshape(3, -1), inertia_kg_m2=np.frombuffer(inertia).reshape(3, 3),
                       period_s=1.0 / rate_hz, continuous_A=PAPER_A_C, R=np.eye(3), r_star=0.1)


@pytest.fixture
def hex_x() -> Frame:
    return load_frame("hex_x")

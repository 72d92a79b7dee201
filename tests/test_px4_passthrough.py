"""deploy/px4/aac_passthrough.main.mix: PX4's simple-mixer rules applied to our 0..1 commands."""

from pathlib import Path

import pytest

MIXER = Path(__file__).resolve().parents[1] / "deploy" / "px4" / "aac_passthrough.main.mix"


def parse(text: str) -> list[list[tuple[int, int, float, float, float, float, float]]]:
    """Mixers as lists of scalers (group, index, negative, positive, offset, lower, upper), as mixer_simple.cpp."""
    mixers: list[list[tuple[int, int, float, float, float, float, float]]] = []
    expected = 0
    for line in text.splitlines():
        if line.startswith("M:"):
            expected = int(line[2:])
            mixers.append([])
        elif line.startswith("S:"):
            group, index, *numbers = (int(v) for v in line[2:].split())
            assert len(numbers) == 5 and expected > len(mixers[-1])
            mixers[-1].append((group, index, *(n / 10000.0 for n in numbers)))
        elif line.strip() and not line.startswith("#"):
            pytest.fail(f"unexpected line {line!r}")
    assert all(len(m) == expected for m in mixers)
    return mixers


def scale(scaler, control: float) -> float:
    """SimpleMixer::scale; with scale_check's limits (offset, lower and upper within +-1.001, lower <= upper)."""
    _, _, negative, positive, offset, lower, upper = scaler
    assert abs(offset) <= 1.001 and -1.001 <= lower <= upper <= 1.001
    output = control * (negative if control < 0.0 else positive) + offset
    return min(max(output, lower), upper)


def test_eight_main_outputs_pass_group_0_controls_through_as_2c_minus_1():
    mixers = parse(MIXER.read_text(encoding="ascii"))
    assert [(m[0][0], m[0][1]) for m in mixers] == [(0, i) for i in range(8)]
    for mixer in mixers:
        (scaler,) = mixer
        assert [scale(scaler, c) for c in (0.0, 0.25, 0.5, 1.0)] == [-1.0, -0.5, 0.0, 1.0]
        assert scale(scaler, -0.2) == -1.0 and scale(scaler, 1.3) == 1.0  # out of range: clamped

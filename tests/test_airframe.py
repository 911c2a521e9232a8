"""The airframe loader: eq. (6) from geometry, Table 1 values, named errors, command law."""
from __future__ import annotations

import re
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from octo_core.airframe import DEFAULT_AIRFRAME, AirframeError, load_airframe, parse_airframe

DEFAULT_TEXT = resources.files("octo_core").joinpath("airframes", DEFAULT_AIRFRAME).read_text()
L_CG = 0.2
K = 3.13e-5
B = 7.5e-7


def eq6(T: np.ndarray) -> np.ndarray:
    """Eq. (6) of the paper written out by hand: [T, tau_phi, tau_theta, tau_psi]."""
    T1, T2, T3, T4, T5, T6, T7, T8 = T
    return np.array([
        T1 + T2 + T3 + T4 + T5 + T6 + T7 + T8,
        L_CG * (T5 + T6 - T1 - T2),
        L_CG * (T3 + T4 - T7 - T8),
        (B / K) * (T1 - T2 - T3 + T4 + T5 - T6 - T7 + T8),
    ])


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "frame.toml"
    path.write_text(text)
    return path


def replace_once(text: str, old: str, new: str) -> str:
    assert text.count(old) == 1, old
    return text.replace(old, new)


def line_of(text: str, needle: str) -> int:
    return next(i for i, line in enumerate(text.splitlines(), start=1) if needle in line)


def test_default_airframe_is_table1_with_the_notes_rotor_constants() -> None:
    af = load_airframe()
    assert af.n_rotors == 8
    assert af.mass_kg == 3.2
    assert af.inertia_kg_m2 == (0.02512, 0.02512, 0.04265)
    assert af.translational_drag == 0.02 and af.rotational_drag == 0.001
    assert af.thrust_coefficient == K and af.drag_coefficient == B
    assert af.thrust_max_N == pytest.approx(K * 560.0**2)
    assert af.hover_thrust_per_rotor_N == pytest.approx(3.2 * 9.81 / 8)
    # coaxial pairs (1,2), (3,4), (5,6), (7,8): same arm, opposite spin, one upper one lower
    for upper, lower in ((0, 1), (2, 3), (4, 5), (6, 7)):
        ru, rl = af.rotors[upper], af.rotors[lower]
        assert ru.position_m[:2] == rl.position_m[:2]
        assert ru.spin == -rl.spin
        assert (ru.lower, rl.lower) == (False, True)


def test_effectiveness_equals_eq6_exactly() -> None:
    B_matrix = load_airframe().effectiveness()
    assert B_matrix.shape == (4, 8)
    by_hand = np.column_stack([eq6(e) for e in np.eye(8)])
    np.testing.assert_array_equal(B_matrix, by_hand)
    for i, e in enumerate(np.eye(8)):  # unit thrust on each rotor
        np.testing.assert_array_equal(B_matrix @ e, eq6(e), err_msg=f"rotor {i + 1}")
    T = np.random.default_rng(0).uniform(0.0, 9.8, 8)
    np.testing.assert_allclose(B_matrix @ T, eq6(T), rtol=1e-14, atol=1e-14)
    assert np.linalg.matrix_rank(B_matrix) == 4


def test_round_trip_text_gives_the_same_airframe(tmp_path: Path) -> None:
    from_file = load_airframe(write(tmp_path, DEFAULT_TEXT))
    default = load_airframe()
    assert from_file.effectiveness().tolist() == default.effectiveness().tolist()
    assert from_file.source == str(tmp_path / "frame.toml")


@pytest.mark.parametrize(("old", "new", "key"), [
    ("mass_kg = 3.2\n", "", "mass_properties.mass_kg"),
    ("mass_kg = 3.2", "mass_kg = -3.2", "mass_properties.mass_kg"),
    ("mass_kg = 3.2", "mass_kg = nan", "mass_properties.mass_kg"),
    ("[0.02512, 0.02512, 0.04265]", "[0.02512, 0.0, 0.04265]", "mass_properties.inertia_kg_m2"),
    ("[0.02512, 0.02512, 0.04265]", "[0.02512, 0.02512, -0.04265]", "mass_properties.inertia_kg_m2"),
    ("[0.02512, 0.02512, 0.04265]", "[0.02512, 0.02512]", "mass_properties.inertia_kg_m2"),
    ("thrust_coefficient_N_s2 = 3.13e-5", "thrust_coefficient_N_s2 = 0", "rotor_model.thrust_coefficient_N_s2"),
    ("omega_max_rad_s = 560.0", "omega_max_rad_s = -1.0", "rotor_model.omega_max_rad_s"),
    ('command_law = "linear_speed"', 'command_law = "cubic"', "rotor_model.command_law"),
    ("gravity_m_s2 = 9.81", 'gravity_m_s2 = "9.81"', "environment.gravity_m_s2"),
    ("[environment]\ngravity_m_s2 = 9.81\n", "", "environment"),
    ("mass_kg = 3.2", "mass_kg = 1" + "0" * 400, "mass_properties.mass_kg"),  # gave an OverflowError traceback
    ("[0.02512, 0.02512, 0.04265]", "[0.02512, 1" + "0" * 400 + ", 0.04265]", "mass_properties.inertia_kg_m2"),
])
def test_bad_value_names_the_key_and_the_file(tmp_path: Path, old: str, new: str, key: str) -> None:
    path = write(tmp_path, replace_once(DEFAULT_TEXT, old, new))
    with pytest.raises(AirframeError) as err:
        load_airframe(path)
    message = str(err.value)
    assert f"'{key}'" in message
    assert message.startswith(str(path))


def test_bad_value_names_its_line(tmp_path: Path) -> None:
    text = replace_once(DEFAULT_TEXT, "mass_kg = 3.2", "mass_kg = -3.2")
    path = write(tmp_path, text)
    with pytest.raises(AirframeError, match=re.escape(f"{path}:{line_of(text, 'mass_kg = -3.2')}:")):
        load_airframe(path)


def test_bad_rotor_value_names_its_own_line(tmp_path: Path) -> None:
    lines = DEFAULT_TEXT.splitlines()
    spin_lines = [i for i, line in enumerate(lines) if line.startswith("spin =")]
    lines[spin_lines[3]] = "spin = 2"
    path = write(tmp_path, "\n".join(lines) + "\n")
    with pytest.raises(AirframeError, match=re.escape(f"{path}:{spin_lines[3] + 1}:")):
        load_airframe(path)


def test_bad_rotor_spin_names_the_rotor(tmp_path: Path) -> None:
    lines = DEFAULT_TEXT.splitlines()
    spin_lines = [i for i, line in enumerate(lines) if line.startswith("spin =")]
    lines[spin_lines[3]] = "spin = 2"
    with pytest.raises(AirframeError, match=re.escape("'rotor[3].spin'")):
        load_airframe(write(tmp_path, "\n".join(lines) + "\n"))


@pytest.mark.parametrize("mangle", [
    lambda text: re.sub(r"position_m = \[.*\]", "position_m = [0.1, 0.1, 0.0]", text),  # one point
    lambda text: text.replace("spin = -1", "spin = 1"),  # all spins equal: no yaw authority
    lambda text: re.sub(r"position_m = \[(.*), (.*), (.*)\]", r"position_m = [\1, 0.0, \3]", text),  # no roll arm
])
def test_rank_deficient_geometry_is_refused(tmp_path: Path, mangle) -> None:
    path = write(tmp_path, mangle(DEFAULT_TEXT))
    with pytest.raises(AirframeError, match=r"rank [0-3], need 4") as err:
        load_airframe(path)
    assert "'rotor'" in str(err.value) and str(path) in str(err.value)


def test_rotors_as_an_array_instead_of_tables_name_the_key_and_line(tmp_path: Path) -> None:
    path = write(tmp_path, "rotor = [1, 2, 3, 4]\n" + re.sub(r"(?s)\[\[rotor\]\].*", "", DEFAULT_TEXT))
    with pytest.raises(AirframeError, match=r":1: key 'rotor': must be \[\[rotor\]\] tables") as err:
        load_airframe(path)
    assert str(path) in str(err.value)


def test_bad_toml_syntax_names_the_line(tmp_path: Path) -> None:
    text = replace_once(DEFAULT_TEXT, "mass_kg = 3.2", "mass_kg = = 3.2")
    path = write(tmp_path, text)
    with pytest.raises(AirframeError, match="not valid TOML") as err:
        load_airframe(path)
    assert str(path) in str(err.value)
    assert f"line {line_of(text, 'mass_kg = = 3.2')}" in str(err.value)


def test_unreadable_file_is_an_airframe_error(tmp_path: Path) -> None:
    with pytest.raises(AirframeError, match="cannot read"):
        load_airframe(tmp_path / "missing.toml")


@pytest.mark.parametrize("law", ["linear_speed", "linear_thrust"])
def test_motor_command_law_round_trip(law: str) -> None:
    text = replace_once(DEFAULT_TEXT, 'command_law = "linear_speed"', f'command_law = "{law}"')
    af = parse_airframe(replace_once(text, "omega_min_rad_s = 0.0", "omega_min_rad_s = 100.0"))
    omega = np.linspace(af.omega_min, af.omega_max, 57)
    u = af.motor_command_from_speed(omega)
    assert u[0] == pytest.approx(0.0) and u[-1] == pytest.approx(1.0)
    assert np.all(np.diff(u) > 0)
    np.testing.assert_allclose(af.speed_from_motor_command(u), omega, rtol=1e-12)
    if law == "linear_speed":
        np.testing.assert_allclose(u, (omega - 100.0) / (560.0 - 100.0), rtol=1e-12)
    else:
        thrust = af.thrust_coefficient * omega**2
        np.testing.assert_allclose(u, (thrust - af.thrust_min_N) / (af.thrust_max_N - af.thrust_min_N), rtol=1e-12)
    # outside the range both directions clip to the limits
    assert af.motor_command_from_speed(np.array([0.0, 1e4])).tolist() == pytest.approx([0.0, 1.0])
    np.testing.assert_allclose(af.speed_from_motor_command(np.array([-0.5, 1.5])), [af.omega_min, af.omega_max])

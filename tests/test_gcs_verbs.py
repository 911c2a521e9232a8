"""`octo-gcs arm|disarm|takeoff|land|rtl|hold|mode|param` against real processes: octo-sitl +
octo-autopilot in lockstep (test_gcs_e2e.Stack), one stack for the module; every wait bounded,
the children stopped at the end. Refusals must carry the STATUSTEXT the autopilot sends with them."""
from __future__ import annotations

import socket
from collections.abc import Callable, Iterator

import pytest

from gcs_tools import gcs_cli
from gcs_tools import param_files as pf
from gcs_tools import transfers as tr
from gcs_tools import vehicle as vh
from processes import free_port
from test_gcs_e2e import Stack

pytestmark = pytest.mark.timeout(300)
START_TIMEOUT_S = 120.0  # the autopilot and the simulator compile their kernels on a cold cache
FLIGHT_TIMEOUT_S = 60.0


@pytest.fixture(scope="module")
def stack(tmp_path_factory) -> Iterator[tuple[Stack, int]]:
    port = free_port(socket.SOCK_DGRAM)
    st = Stack(tmp_path_factory.mktemp("verbs"), port)
    try:
        observe(st, port, lambda s: s.armable, START_TIMEOUT_S, "armable")
        yield st, port
    finally:
        st.stop()


def observe(st: Stack, port: int, until: Callable[[vh.VehicleReport], bool], timeout: float, what: str) -> None:
    """Listen on the verbs' port (no HEARTBEAT, as the verbs) until the vehicle's state satisfies `until`."""
    with vh.Vehicle(f"udpin:127.0.0.1:{port}", heartbeat=False) as v:
        try:
            v.wait_heartbeat(timeout)
            v.wait_for(lambda _m: until(v.state), timeout, what)
        except tr.VehicleTimeout as exc:
            raise AssertionError(f"{exc} (autopilot {'running' if st.autopilot.poll() is None else 'exited'}):\n"
                                 f"{st.errors()}") from None


@pytest.fixture
def octo(stack, capsys) -> Callable[..., tuple[int, str, str]]:
    """Run `octo-gcs ARGV` on the stack's port: (exit code, stdout, stderr)."""
    _st, port = stack

    def run(*argv: str) -> tuple[int, str, str]:
        code = gcs_cli.main([*argv, "--connect", f"udpin:127.0.0.1:{port}", "--heartbeat-timeout", "20"])
        out = capsys.readouterr()
        return code, out.out, out.err
    return run


def test_flight_verbs_fly_and_refusals_say_why(stack, octo) -> None:
    st, port = stack
    code, _, err = octo("takeoff")
    assert code == 1 and "NAV_TAKEOFF refused: MAV_RESULT_DENIED; vehicle says: Takeoff denied: disarmed" in err
    code, _, err = octo("mode", "manual")
    assert code == 1 and "DO_SET_MODE refused: MAV_RESULT_DENIED; vehicle says: Mode 1/0 unsupported" in err
    code, _, err = octo("mode", "auto.mission")
    assert code == 1 and "vehicle says: Mission mode denied: no mission" in err

    code, out, err = octo("arm")
    assert (code, out) == (0, "armed\n"), err
    assert octo("takeoff", "2")[:2] == (0, "taking off to 2 m above home\n")
    observe(st, port, lambda s: s.mode == "AUTO.LOITER" and s.altitude_m is not None and s.altitude_m > 1.9,
            FLIGHT_TIMEOUT_S, "up at 2 m, holding")
    code, _, err = octo("disarm")
    assert code == 1 and ("COMPONENT_ARM_DISARM refused: MAV_RESULT_DENIED; vehicle says: "
                          "Disarming denied: in air (force to kill)") in err
    assert octo("mode", "auto.rtl")[:2] == (0, "mode AUTO.RTL\n")
    observe(st, port, lambda s: s.mode == "AUTO.RTL", 10.0, "mode AUTO.RTL")
    assert octo("hold")[:2] == (0, "holding (AUTO.LOITER)\n")
    observe(st, port, lambda s: s.mode == "AUTO.LOITER" and s.armed, 10.0, "holding, still armed")
    assert octo("land")[:2] == (0, "landing\n")
    observe(st, port, lambda s: not s.armed and s.landed_state == 1, FLIGHT_TIMEOUT_S, "landed and disarmed")

    assert octo("arm")[0] == 0 and octo("takeoff")[:2] == (0, "taking off to MIS_TKO_ALT\n")
    observe(st, port, lambda s: s.altitude_m is not None and s.altitude_m > 2.0, FLIGHT_TIMEOUT_S, "up")
    assert octo("rtl")[:2] == (0, "returning to launch\n")
    observe(st, port, lambda s: not s.armed and s.landed_state == 1, FLIGHT_TIMEOUT_S, "back, landed, disarmed")
    assert octo("arm")[0] == 0 and octo("disarm")[:2] == (0, "disarmed\n")
    observe(st, port, lambda s: not s.armed, 10.0, "disarmed")


def test_param_verbs_get_set_list_save_load(stack, octo, tmp_path) -> None:
    assert octo("param", "get", "MIS_SPEED")[:2] == (0, "MIS_SPEED 1\n")
    assert octo("param", "set", "MIS_SPEED", "1.5")[:2] == (0, "MIS_SPEED 1 -> 1.5\n")
    code, _, err = octo("param", "set", "ABS_GAM_X", "100")
    assert code == 1 and ("ABS_GAM_X 100 refused: the vehicle kept 0.5; vehicle says: ABS_GAM_X refused: "
                          "outside [GMIN, GMAX]") in err
    code, _, err = octo("param", "get", "NO_SUCH")
    assert code == 1 and "PARAM_VALUE NO_SUCH (does the vehicle have such a parameter?) did not come" in err

    code, out, err = octo("param", "list")
    lines = out.splitlines()
    assert code == 0 and f"{len(lines)} parameters" in err and len(lines) > 50
    assert "MIS_SPEED 1.5" in lines and lines == sorted(lines, key=lambda ln: ln.split()[0])

    qgc, mavproxy = tmp_path / "saved.params", tmp_path / "saved.parm"
    assert octo("param", "save", str(qgc))[0] == 0
    assert octo("param", "save", str(mavproxy), "--format", "mavproxy")[0] == 0
    saved = pf.read_params(qgc)
    assert saved.format == "qgc" and pf.read_params(mavproxy).format == "mavproxy"
    listed = {ln.split()[0]: float(ln.split()[1]) for ln in lines}
    assert {e.name: pf.float32(e.value) for e in saved.entries} == {k: pf.float32(v) for k, v in listed.items()}
    assert {e.name: pf.float32(e.value) for e in pf.read_params(mavproxy).entries} == \
        {e.name: pf.float32(e.value) for e in saved.entries}

    # γ above its bound first, the bound after it (name order, as QGC sorts): the second pass sets γ
    raised = tmp_path / "raised.params"
    raised.write_text("# Vehicle-Id Component-Id Name Value Type\n1\t1\tABS_GAM_X\t20\t9\n"
                      "1\t1\tABS_GMAX_X\t30\t9\n1\t1\tMIS_SPEED\t1.5\t9\n")
    code, out, _ = octo("param", "load", str(raised))
    assert code == 0 and "ABS_GMAX_X 10 -> 30" in out and "ABS_GAM_X 0.5 -> 20" in out
    assert f"{raised} (qgc): 3 parameters, 2 changed, 1 already so" in out
    assert octo("param", "get", "ABS_GAM_X")[1] == "ABS_GAM_X 20\n"

    # A malformed or unfitting file changes nothing, not even its good lines (exit 2).
    for name, text, problem in (
            ("bad.parm", "MIS_CLIMB_SPD 2\nMIS_DESC_SPD 2\nMIS_SPEED abc\n",
             ":3: MIS_SPEED: value 'abc' is not a number"),
            ("unknown.parm", "MIS_CLIMB_SPD 2\nNO_SUCH 1\n", ":2: NO_SUCH: the vehicle has no such parameter"),
            ("typed.params", "1\t1\tMIS_CLIMB_SPD\t2\t9\n1\t1\tMIS_DESC_SPD\t2\t6\n",
             ":2: MIS_DESC_SPD: type 6 in the file, 9 on the vehicle"),
            ("camera.params", "1\t1\tMIS_CLIMB_SPD\t2\t9\n1\t100\tMIS_DESC_SPD\t2\t9\n",
             ":2: MIS_DESC_SPD: component 100")):
        path = tmp_path / name
        path.write_text(text)
        code, _, err = octo("param", "load", str(path))
        assert code == 2 and f"{path}{problem}" in err and "(nothing was set)" in err, err
        assert octo("param", "get", "MIS_CLIMB_SPD")[1] == "MIS_CLIMB_SPD 1\n", name

    # Refused by the vehicle: the others are set, the refusal is reported with its reason, exit 1.
    refused = tmp_path / "refused.parm"
    refused.write_text("ABS_GAM_X 100\nMIS_CLIMB_SPD 2\n")
    code, out, err = octo("param", "load", str(refused))
    assert code == 1 and "MIS_CLIMB_SPD 1 -> 2" in out
    assert "1 changed, 0 already so, 1 refused: ABS_GAM_X 100 refused: the vehicle kept 20; vehicle says: " \
           "ABS_GAM_X refused: outside [GMIN, GMAX]" in err

    # Loading what was saved puts every value back.
    code, out, _ = octo("param", "load", str(qgc))
    assert code == 0 and "ABS_GAM_X 20 -> 0.5" in out and "MIS_CLIMB_SPD 2 -> 1" in out
    code, out, _ = octo("param", "list")
    assert out.splitlines() == lines

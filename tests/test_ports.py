"""The port scheme (octo_core.ports): PX4 SITL's ports for instances 0..9, and no two ports of
any allowed instances the same but the ground stations' 14550, which every instance shares."""
from __future__ import annotations

from dataclasses import astuple

import pytest

from gcs_tools import gcs_cli
from octo_core.ports import MAX_INSTANCE, PX4_INSTANCES, StackPorts, instance_port


def test_instances_0_to_9_have_px4_sitls_ports() -> None:
    for n in range(PX4_INSTANCES):
        p = StackPorts.for_instance(n)
        assert (p.sim, p.gcs_bind, p.gcs_remote, p.api_bind, p.api_remote) == \
            (4560 + n, 18570 + n, 14550, 14580 + n, 14540 + n)
        assert (p.bridge_bind, p.bridge_remote, p.zenoh) == (14590 + n, 14560 + n, 7447 + n)


def test_every_port_of_every_allowed_instance_is_distinct_but_the_shared_14550() -> None:
    owner: dict[int, tuple[int, str]] = {}
    for n in range(MAX_INSTANCE + 1):
        p = StackPorts.for_instance(n)
        assert p.gcs_remote == 14550
        for role, port in vars(p).items():
            if role == "gcs_remote":
                continue
            assert port not in owner and port != 14550, (n, role, port, owner.get(port))
            owner[port] = (n, role)
            assert 1024 <= port < 32768  # not privileged, and below the OS's ephemeral range
    assert len(owner) == 7 * (MAX_INSTANCE + 1)


def test_instances_outside_the_scheme_are_refused() -> None:
    for n in (-1, MAX_INSTANCE + 1):
        with pytest.raises(ValueError, match=f"0..{MAX_INSTANCE}"):
            StackPorts.for_instance(n)


def test_instance_port_maps_a_role_to_the_same_role_of_another_instance() -> None:
    p0 = StackPorts.for_instance(0)
    for n in (0, 3, 10, 171, MAX_INSTANCE):
        assert tuple(instance_port(port, n) for port in astuple(p0)) == astuple(StackPorts.for_instance(n))
    assert instance_port(5760, 2) == 5762  # outside the scheme: + N, as PX4's


@pytest.mark.parametrize(("connect", "instance", "port"), [
    ("udpin:127.0.0.1:14540", 3, 14543), ("udpin:127.0.0.1:14540", 37, 24037), ("udpin:127.0.0.1:14550", 37, 14550)])
def test_octo_gcs_instance_takes_that_instances_port_of_the_same_role(capsys, connect, instance, port) -> None:
    """No vehicle there: the error names the port it listened on (or found taken)."""
    assert gcs_cli.main(["clear", "--connect", connect, "--instance", str(instance), "--heartbeat-timeout", "0.1"]) == 1
    assert str(port) in capsys.readouterr().err

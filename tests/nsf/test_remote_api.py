"""One remote interface: every implementation of the coordinator's remote API (the Coordinator,
the socket client, the Ray hub actor and its proxy) has every method of `buffer.remote.
CoordinatorAPI`, with its parameters, defined on the class itself (no forwarding by setattr or
`__getattr__`), and the socket service serves exactly those methods."""
from __future__ import annotations

import inspect

import pytest

from buffer import Coordinator, CoordinatorClient
from buffer.remote import METHODS, CoordinatorAPI


def _protocol_methods() -> dict[str, inspect.Signature]:
    return {name: inspect.signature(member) for name, member in vars(CoordinatorAPI).items()
            if inspect.isfunction(member) and not name.startswith("_")}


def _implementations() -> list[type]:
    ray = pytest.importorskip("ray")
    assert ray  # the hub actor's module imports Ray
    from nsf.job.cluster.actors import HubActor, HubProxy
    return [Coordinator, CoordinatorClient, HubActor, HubProxy]


def test_the_served_methods_are_the_protocols():
    assert tuple(_protocol_methods()) == METHODS


@pytest.mark.parametrize("index", range(4), ids=["Coordinator", "CoordinatorClient", "HubActor", "HubProxy"])
def test_each_implementation_defines_every_method_with_its_parameters(index):
    cls = _implementations()[index]
    assert "__getattr__" not in vars(cls)
    for name, wanted in _protocol_methods().items():
        defined = next((vars(base)[name] for base in cls.__mro__ if name in vars(base)), None)
        assert inspect.isfunction(defined), f"{cls.__name__}.{name} is not defined"
        assert defined.__qualname__ == f"{cls.__name__}.{name}", f"{cls.__name__}.{name} comes from {defined.__qualname__}"
        got = inspect.signature(defined)
        # Ray adds a keyword-only _ray_trace_ctx to an actor class's methods once ray.remote has seen it
        params = [(p.name, p.default) for p in got.parameters.values() if not p.name.startswith("_ray_")]
        assert params == [(p.name, p.default) for p in wanted.parameters.values()], f"{cls.__name__}.{name}{got} != {wanted}"

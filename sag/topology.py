"""The one definition of the cluster's roles.

``sag up`` starts exactly these roles with exactly these commands, and
``tests/test_deploy.py`` checks that docker-compose.yml does the same, so the
local cluster that CI runs is what compose runs.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RoleSpec:
    """One role of the cluster.

    Attributes:
        name: the role (and compose service) name.
        command: the ``sag`` sub-command and flags that start it.
        scalable: whether several instances may run (``--scale``).
        replicas: how many ``sag up`` starts by default.
        after: roles that must be up first.
    """

    name: str
    command: tuple[str, ...]
    scalable: bool = False
    replicas: int = 1
    after: tuple[str, ...] = ()


TOPOLOGY: tuple[RoleSpec, ...] = (
    RoleSpec("router", ("router",)),
    RoleSpec("replay", ("replay",), after=("router",)),
    RoleSpec("learner", ("learner",), after=("router", "replay")),
    RoleSpec("actor", ("actor",), scalable=True, replicas=2, after=("router", "replay", "learner")),
    RoleSpec("labeler", ("labeler",), scalable=True, replicas=1, after=("router",)),
)


def role(name: str) -> RoleSpec:
    for spec in TOPOLOGY:
        if spec.name == name:
            return spec
    raise KeyError(name)

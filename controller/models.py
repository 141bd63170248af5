"""The coach's Subnode-GWR, built the one way every command that learns an exercise builds it."""
from __future__ import annotations

from gwr.params import GWRParams
from gwr.subnode import SubnodeGWR

SEED = 0


def coaching_model(params: GWRParams | None = None, seed: int | None = SEED) -> SubnodeGWR:
    """An unfitted Subnode-GWR with the service's choices: each user follows their own subnodes
    (``selection="user"``) and learns when any joint of their first frame would be red
    (``learning_trigger="any_joint"``)."""
    return SubnodeGWR(params or GWRParams(), random_state=seed, selection="user", learning_trigger="any_joint")


def simulated_expert_model(avatar: str = "01", params: GWRParams | None = None) -> SubnodeGWR:
    """The coach's model trained on the correct performance of a simulated avatar (a fraction of a
    second): the model of a session given none. Only then is the simulated world loaded."""
    from sim.dataset import generate  # noqa: PLC0415 - a session given a model never loads sim/

    return coaching_model(params).fit(generate(avatar, "correct"))

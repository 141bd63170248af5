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

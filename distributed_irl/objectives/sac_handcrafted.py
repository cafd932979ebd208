"""SAC on the paper's hand-crafted reward (Eq. 1-3): the baseline that learns no reward."""

from __future__ import annotations

from distributed_irl.objectives.base import Objective


class SACHandcrafted(Objective):
    """`train.algo: sac_handcrafted`: SAC on the env's stored rewards; no demonstrations, no reward learner."""

    reward_data = "none"

"""Training objectives by name: `train.algo` looks one up in `registry.OBJECTIVES`.

An objective says what its reward update reads (`reward_data`: replay episodes, fresh roll-outs or
nothing), how often it updates (`reward_every`), how SAC's batches get their rewards (`relabelling`)
and what one reward update does, its loss included (`update`). The schedule, the learners and both
runtimes (serial and Ray) are shared. ReplayIRL, ReplayAIRL, det-MEDIRL and SAC on the hand-crafted
reward are four registrations; to add one, subclass `Objective` and register it before loading the config:

    class MyIRL(Objective):
        reward_data = "replay"

        def update(self, model, expert, agent, policy):
            expert_reward, agent_reward = model.rewards(expert, agent)
            loss = agent_reward.mean() - expert_reward.mean()
            return {"reward_loss": float(loss.detach()), "reward_lr": model.step(loss)}

    OBJECTIVES.register("my_irl", MyIRL)
"""

from distributed_irl.objectives.base import Objective, Relabelling, make_objective

__all__ = ["Objective", "Relabelling", "make_objective"]

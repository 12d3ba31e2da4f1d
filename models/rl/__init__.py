"""Reinforcement learning: the TD3 learner (:mod:`models.rl.td3`, :mod:`models.rl.networks`),
the replay memory, the online world-model learner, training (:mod:`models.rl.train`, ``cbfqp
train``) and the trained policy behind the policy protocol (:mod:`models.rl.policy`)."""

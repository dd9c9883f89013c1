"""The tagrl service: Ray actors, the job entrypoint and the command line around `tagrl`.

Wiring and transport only -- no RL maths: the rollout actors wrap `tagrl.rl.rollout.RolloutWorker`
and the trainer is `tagrl.train.Trainer`, the same loop the inline backend runs.
"""

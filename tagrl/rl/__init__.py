"""MAPPO with the TAGRL schedule: GAE, schedule, buffer, networks, loss and learner, rollout.

Pure library: torch and numpy only; Ray, gRPC and Prometheus live in `services/`.
"""

"""`tagrl reproduce`: the paper's experiments (Figs. 4-10), with baselines and the RLlib peer.

`experiments` defines them, `runs` trains and evaluates (a `tagrl train` process per run),
`stats` has the bootstrap intervals, `plots` the figures, `rllib_peer` the RLlib PPO run.
"""

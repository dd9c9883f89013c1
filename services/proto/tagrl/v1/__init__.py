"""Generated gRPC code of tagrl.proto and its generator (services/proto/generate.py)."""

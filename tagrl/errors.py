"""Errors that end a run after it started (exit code 1), beside `tagrl.config.ConfigError` (a
bad setting, exit 2, nothing written) and `tagrl.rl.checkpoint.CheckpointError`."""


class RunError(RuntimeError):
    """The run stopped for good: a rollout worker kept dying, updates kept failing, the disk
    filled. Its last complete checkpoint stands, and --resume continues from it."""


def first_line(exc: BaseException) -> str:
    """The first line of an exception's message (Ray's carry whole remote tracebacks)."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__

"""Errors that end a command: a run that stopped after it started (`RunError`, exit code 1) and
a checkpoint that cannot be used (`CheckpointError`, exit 2), beside
`tagrl.config.ConfigError` (a bad setting, exit 2, nothing written). Light to import: the
command line's error boundary needs them before anything heavy is loaded."""


class RunError(RuntimeError):
    """The run stopped for good: a rollout worker kept dying, updates kept failing, the disk
    filled. Its last complete checkpoint stands, and --resume continues from it."""


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable or of another format."""


def first_line(exc: BaseException) -> str:
    """The first line of an exception's message (Ray's carry whole remote tracebacks)."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__

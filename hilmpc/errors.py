"""Errors that the command line reports as one line with exit code 2."""

from __future__ import annotations


class InputError(Exception):
    """Bad user input: names the file, the key and what is wrong.

    ``str(err)`` is the one-line message printed by the CLI, e.g.
    ``models/x.toml: sections[0].inner_diameter: must be smaller than outer_diameter``.
    """

    def __init__(self, file: str | None, key: str | None, problem: str) -> None:
        self.file = file
        self.key = key
        self.problem = problem
        parts = [p for p in (file, key) if p]
        super().__init__(": ".join([*parts, problem]))

    def __reduce__(self):
        # rebuilt from its three parts: an error raised in a sweep's worker process
        # reaches the parent as itself (not as a pool broken by its unpickling)
        return (type(self), (self.file, self.key, self.problem))


class NumericalFailure(RuntimeError):  # noqa: N818 (a failure, not a bug)
    """A simulation or solver produced a non-finite or diverging result."""


class RunFailure(RuntimeError):  # noqa: N818 (a failure, not a bug)
    """A run could not finish for a reason outside its input and numerics (a worker
    process killed, say); the CLI prints one line and exits with code 1."""


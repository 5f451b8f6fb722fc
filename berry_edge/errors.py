"""The one exception type the command line turns into a one-line message and exit code 2."""


class BerryError(Exception):
    """Bad input from a user: unknown chip, malformed file, value out of range, ...

    The message must name the problem (and the file and field where there is one); the CLI
    prints it on one line, without a traceback, and exits with code 2.
    """


class ClusterError(BerryError):
    """The Dask cluster failed under a run (the scheduler lost, no worker left, workers
    without this berry-edge): exit code 2 like any failing environment. The tasks finished
    before are kept, so the CLI adds the command that continues: `resume`, or the command
    as typed when re-running it resumes."""

    def __init__(self, message: str, resume: str | None = None):
        super().__init__(message)
        self.resume = resume

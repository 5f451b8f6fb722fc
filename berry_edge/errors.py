"""The one exception type the command line turns into a one-line message and exit code 2."""


class BerryError(Exception):
    """Bad input from a user: unknown chip, malformed file, value out of range, ...

    The message must name the problem (and the file and field where there is one); the CLI
    prints it on one line, without a traceback, and exits with code 2.
    """

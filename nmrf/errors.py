"""Error types shared by every command.

``InputError`` is the one exception the CLI turns into a one-line message and
exit code 2: anything a user can fix by changing a file or an option.
"""


class InputError(ValueError):
    """Bad user input (file content, option value). The message names what and why."""


class VerificationError(RuntimeError):
    """A numerical failure during a computation whose result must be trusted.

    Callers that verify safety treat it as "not verified", never as "safe".
    """

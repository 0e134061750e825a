"""The one error type that means "the user's input is wrong", which the CLI turns into exit status 2."""


class InputError(Exception):
    """Bad input: the message names the file (or option) and what is wrong with it, on one line."""

"""The one error type that means "the user's input is wrong", which the CLI turns into exit status 2."""


class InputError(Exception):
    """Bad input: the message names the file (or option) and what is wrong with it, on one line."""


def describe_error(exc: BaseException) -> str:
    """A library's exception in a few words for an InputError: its type and the first line of its
    text (torch and pickle explain at length, over many lines)."""
    lines = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {lines[0]}" if lines else type(exc).__name__

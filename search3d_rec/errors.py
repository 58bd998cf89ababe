"""Errors that reach the user as one line (exit code 2), never as a traceback."""


class InputError(Exception):
    """Bad input or usage. The message is one line: what is wrong and how to fix it."""


class FrameReadError(InputError):
    """One frame could not be read; callers that can go on skip it and count it."""

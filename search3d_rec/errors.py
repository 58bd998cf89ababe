"""Errors that reach the user as one line (exit code 2), never as a traceback."""


class InputError(Exception):
    """Bad input or usage. The message is one line: what is wrong and how to fix it."""


class FrameReadError(InputError):
    """One frame could not be read; callers that can go on skip it and count it."""


def run_script(main) -> None:
    """Run an example script's `main()`: an InputError ends it with one line on stderr and exit code 2."""
    import sys

    try:
        main()
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(2) from None

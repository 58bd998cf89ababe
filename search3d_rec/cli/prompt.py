"""The terminal prompt of `query --interactive` and `run --interactive`.

On a terminal: prompt_toolkit with history (Up/Down, suggestions from earlier questions), Tab completion of
the encoder's vocabulary (the demo encoder's closed word list) and of the commands; Ctrl-C clears the line,
Ctrl-D or `:quit` ends the session (exit 0). Without a terminal (a pipe, a test) the lines of stdin are
read as they come, with no prompt. Each answer is printed as `query` prints it (a table, or one JSON
line per answer with `--json`); a refused question is one `error:` line and the session goes on.
"""

from __future__ import annotations

import itertools
import json
import sys
from collections.abc import Iterable, Iterator

from search3d_rec.cli.common import format_result, result_json
from search3d_rec.cli.session import COMMANDS, QuerySession
from search3d_rec.errors import InputError
from search3d_rec.interrupts import Terminated
from search3d_rec.jsonable import to_jsonable
from search3d_rec.retrieval import MODES, TARGETS

CHOICES = {":level": TARGETS, ":mode": MODES}


def make_completer(words: Iterable[str]):
    """A prompt_toolkit completer: commands and their choices after ':', else the vocabulary's words."""
    from prompt_toolkit.completion import Completer, Completion

    vocabulary = sorted(set(words))

    class SessionCompleter(Completer):
        def get_completions(self, document, complete_event):
            text = document.text_before_cursor
            word = document.get_word_before_cursor(WORD=True)
            if text.lstrip().startswith(":"):
                head, sep, rest = text.lstrip().partition(" ")
                options = CHOICES.get(head.lower(), ()) if sep else list(COMMANDS)
                word = rest.strip() if sep else head
            else:
                options = vocabulary
            lower = word.lower()
            for option in options:
                if option.startswith(lower) and option != lower:
                    yield Completion(option, start_position=-len(word))

    return SessionCompleter()


def prompt_text(session: QuerySession) -> str:
    s = session.settings
    return f"query [{s.level}, {s.mode}, top {s.top}]> "


def terminal_lines(session: QuerySession) -> Iterator[str]:
    """Lines typed at a prompt_toolkit prompt; Ctrl-C clears the line, Ctrl-D ends."""
    from prompt_toolkit import PromptSession
    from prompt_toolkit.auto_suggest import AutoSuggestFromHistory
    from prompt_toolkit.history import InMemoryHistory

    prompt = PromptSession(
        history=InMemoryHistory(),
        completer=make_completer(session.vocabulary()),
        auto_suggest=AutoSuggestFromHistory(),
        complete_while_typing=True,
    )
    while True:
        try:
            yield prompt.prompt(prompt_text(session))
        except KeyboardInterrupt:  # Ctrl-C at the prompt: a fresh line
            continue
        except EOFError:  # Ctrl-D
            return


def piped_lines(stream) -> Iterator[str]:
    if hasattr(stream, "reconfigure"):
        stream.reconfigure(errors="replace")  # undecodable bytes become U+FFFD: a refused word, not a crash
    for line in stream:
        yield line.rstrip("\n")


def interact(
    session: QuerySession, *, as_json: bool = False, lines: Iterable[str] | None = None, first: Iterable[str] = ()
) -> int:
    """Answer the `first` questions, then every line until `:quit` or the end of input; returns the exit
    code (0)."""
    tty = sys.stdin.isatty() and sys.stdout.isatty()
    if lines is None:
        lines = terminal_lines(session) if tty else piped_lines(sys.stdin)
    if tty:
        words = len(session.vocabulary())
        print(f"{words or 'an open'} vocabulary{' words' if words else ''}; :help lists the commands", flush=True)
    for line in itertools.chain(first, lines):
        try:
            reply = session.handle(line)
        except InputError as err:
            print(f"error: {err}", file=sys.stderr, flush=True)
            continue
        except Terminated:
            raise
        except KeyboardInterrupt:  # Ctrl-C while answering: back to the prompt
            print("interrupted", file=sys.stderr, flush=True)
            continue
        if reply.quit:
            break
        if reply.message:
            print(reply.message, flush=True)
        if reply.answer is not None:
            if as_json:
                row = {**result_json(reply.answer.result), "index": reply.answer.index}
                print(json.dumps(to_jsonable(row)), flush=True)
            else:
                print(format_result(reply.answer.result), flush=True)
    return 0

"""A question-and-answer session on one built scene: the scene and the encoder are loaded once, each
question is answered (text encoding + hierarchical search) and recorded on the `query` timeline of a live
recording. The terminal prompt (`cli.prompt`) and the web page (`cli.webapp`) both drive one of these.

Small commands change how the next questions are answered: `:level object|segment|auto`, `:mode
avg|max|segment`, `:top N`; `:help` lists them, `:quit` ends the session.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np

from search3d_rec.errors import InputError
from search3d_rec.retrieval import MODES, TARGETS, QueryResult, Searcher

MAX_TOP = 100  # results per question a session shows at most
COMMANDS = {
    ":level": "object | segment | auto — which level answers (auto: parts and attributes → segments)",
    ":mode": "avg | max | segment — how a segment is scored (avg: mean of object and segment cosines)",
    ":top": "N — results per question",
    ":help": "this list",
    ":quit": "end the session (Ctrl-D does the same)",
}


@dataclass
class Settings:
    """How questions are answered; changed by the `:level`, `:mode` and `:top` commands."""

    level: str = "auto"
    mode: str = "avg"
    top: int = 10

    def checked(self) -> Settings:
        if self.level not in TARGETS:
            raise InputError(f"unknown level {self.level!r}; use one of {', '.join(TARGETS)}")
        if self.mode not in MODES:
            raise InputError(f"unknown mode {self.mode!r}; use one of {', '.join(MODES)}")
        if not isinstance(self.top, int) or not 1 <= self.top <= MAX_TOP:
            raise InputError(f"top must be a whole number from 1 to {MAX_TOP}, got {self.top!r}")
        return self


@dataclass
class Answer:
    """One answered question: the result, its index on the `query` timeline and what it cost (ms)."""

    result: QueryResult
    index: int
    settings: Settings
    timings_ms: dict[str, float] = field(default_factory=dict)


@dataclass
class Reply:
    """What one line of input produced: an answer, a message (a changed setting, help), or quit."""

    answer: Answer | None = None
    message: str = ""
    quit: bool = False


class QuerySession:
    """Answers questions on `scene` (a loaded `SceneFile` or anything with `.mesh` and `.hierarchy`).

    `recorder`: an object with `answer(index, result, mesh, hierarchy)` (recorders.rerun.live), or None.
    `first_index`: the `query` timeline value of the first answer (after a run's own queries). Thread-safe:
    one question at a time."""

    def __init__(
        self, scene, encoder, settings: Settings | None = None, *, recorder=None, first_index: int = 0,
        max_chars: int | None = None,
    ) -> None:
        self.scene = scene
        self.mesh, self.hierarchy = scene.mesh, scene.hierarchy
        self.encoder = encoder
        self.settings = (settings or Settings()).checked()
        self.searcher = Searcher(self.hierarchy, encoder, mode=self.settings.mode, top=self.settings.top)
        index = self.searcher.index  # the first product starts BLAS (≈ 20 ms): at load, not at the first question
        index.cosines(np.zeros((1, index.dim), np.float32), index.object_matrix, index.object_valid)
        self.recorder = recorder
        self.next_index = int(first_index)
        self.max_chars = max_chars
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ vocabulary (completion)

    def vocabulary(self) -> list[str]:
        """The words the encoder knows (the demo encoder's closed vocabulary), or [] for an open one."""
        vocab = getattr(self.encoder, "vocab", None)
        if vocab is None:
            return []
        return sorted(set(vocab.words) | set(vocab.aliases))

    # ------------------------------------------------------------------ input lines

    def handle(self, line: str) -> Reply:
        """One line typed at the prompt: a `:command` or a question. Bad input raises InputError."""
        text = line.strip()
        if not text:
            return Reply()
        if text.startswith(":"):
            return self.command(text)
        return Reply(answer=self.ask(text))

    def command(self, text: str) -> Reply:
        name, _, arg = text.partition(" ")
        name, arg = name.lower(), arg.strip()
        if name in (":quit", ":q", ":exit"):
            return Reply(quit=True)
        if name in (":help", ":h", ":?"):
            return Reply(message=help_text())
        if name in (":level", ":mode", ":top"):
            if not arg:
                return Reply(message=f"{name[1:]} is {getattr(self.settings, name[1:])}")
            self.change(**{name[1:]: arg})
            return Reply(message=f"{name[1:]}: {getattr(self.settings, name[1:])}")
        raise InputError(f"unknown command {name!r}; the commands are {', '.join(COMMANDS)}")

    def change(self, level: str | None = None, mode: str | None = None, top: int | str | None = None) -> Settings:
        """Change the settings of the next questions (validated as a whole before anything changes)."""
        new = Settings(self.settings.level, self.settings.mode, self.settings.top)
        if level is not None:
            new.level = str(level).lower()
        if mode is not None:
            new.mode = str(mode).lower()
        if top is not None:
            try:
                new.top = int(top)
            except ValueError:
                raise InputError(f"top must be a whole number from 1 to {MAX_TOP}, got {top!r}") from None
        self.settings = new.checked()
        return self.settings

    # ------------------------------------------------------------------ questions

    def ask(self, text: str, settings: Settings | None = None) -> Answer:
        """Answer one question with `settings` (default: the session's) and record it.

        Raises InputError for text the encoder refuses (the demo encoder names the unknown words); a
        refused question is not recorded and takes no index."""
        text = text.strip()
        if not text:
            raise InputError("the question is empty; type some words, e.g. 'seat of the chair'")
        if self.max_chars is not None and len(text) > self.max_chars:
            raise InputError(f"the question is {len(text)} characters long; at most {self.max_chars} are read")
        s = (settings or self.settings).checked()
        with self._lock:
            t0 = time.perf_counter()
            embedding = self.searcher.embed([text])
            t1 = time.perf_counter()
            result = self.searcher.index.search(embedding, [text], s.level, s.mode, s.top)[0]
            t2 = time.perf_counter()
            index = self.next_index
            if self.recorder is not None:
                self.recorder.answer(index, result, self.mesh, self.hierarchy)
            t3 = time.perf_counter()
            self.next_index += 1
        timings = {"encode": (t1 - t0) * 1e3, "search": (t2 - t1) * 1e3, "record": (t3 - t2) * 1e3}
        timings["total"] = (t3 - t0) * 1e3
        return Answer(result, index, Settings(s.level, s.mode, s.top), timings)


def help_text() -> str:
    lines = ["type a question (e.g. 'seat of the armchair', 'wooden'), or a command:"]
    lines += [f"  {name:<7} {what}" for name, what in COMMANDS.items()]
    lines.append("Tab completes words, Up/Down walk the history, Ctrl-C clears the line, Ctrl-D ends.")
    return "\n".join(lines)

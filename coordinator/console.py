"""What the job commands print on the user's terminal: the live progress line and the result."""

from __future__ import annotations

import json
import sys
import time
from typing import Any


class ProgressLine:
    """One status line, rewritten in place on a terminal, one line per update otherwise."""

    def __init__(self, out=None, min_interval: float = 0.5):
        self.out = out or sys.stdout
        self.tty = self.out.isatty()
        self.min_interval = min_interval
        self._last = 0.0
        self._text = ""

    @staticmethod
    def format(u: dict[str, Any]) -> str:
        parts = [f"{u.get('state', '?')}/{u.get('phase', '?')}"]
        if "iteration" in u:
            parts.append(f"iteration {u['iteration']}/{u.get('max_iterations', '?')}")
        if u.get("jump_height") is not None:
            parts.append(f"jump {100 * u['jump_height']:.2f} cm")
        if u.get("fe_percent") is not None:
            parts.append(f"FE {u['fe_percent']:.2f} %")
        if "database_size" in u:
            parts.append(f"db {u['database_size']}")
        if "calls" in u:
            parts.append(f"{u['calls']} sims")
        if "elapsed" in u:
            m, s = divmod(int(u["elapsed"]), 60)
            parts.append(f"{m:02d}:{s:02d}")
        return " | ".join(parts)

    def show(self, update: dict[str, Any], force: bool = False) -> None:
        now = time.monotonic()
        text = self.format(update)
        if text == self._text or (not force and now - self._last < self.min_interval):
            return
        self._last, self._text = now, text
        if self.tty:
            self.out.write("\r\x1b[2K" + text)
        else:
            self.out.write(text + "\n")
        self.out.flush()

    def end(self) -> None:
        if self.tty and self._text:
            self.out.write("\n")
            self.out.flush()


def print_result(result: dict[str, Any], as_json: bool) -> None:
    if as_json:
        print(json.dumps(result, indent=2, sort_keys=True))

"""Long command-line jobs (train, poses): progress as tqdm bars or JSON lines, and SIGTERM as a clean stop.

JSON lines are what the Blender add-on reads from its child process: one object per line on stdout, each with
an "event" field ("stage", "progress", "step", "start", "cancelled", "done").
"""

from __future__ import annotations

import json
import signal
import threading
import time
from contextlib import contextmanager

from tqdm import tqdm

PROGRESS_INTERVAL = 0.2  # seconds between two JSON progress lines of one stage (its last is always printed)


def emitter(mode: str):
    """emit(event, **fields): a JSON line on stdout in mode 'json', nothing otherwise."""
    def emit(event: str, **fields) -> None:
        if mode == "json":
            print(json.dumps({"event": event, **fields}), flush=True)
    return emit


class StageProgress:
    """progress(stage, done, total) for the stages of a job: a tqdm bar per stage (mode 'bar'), or throttled
    JSON 'progress' lines (mode 'json')."""

    def __init__(self, mode: str):
        self.mode, self.emit = mode, emitter(mode)
        self.stage, self.bar, self.last = None, None, 0.0

    def __call__(self, stage: str, done: int, total: int) -> None:
        if stage != self.stage:
            self.close()
            self.stage = stage
            if self.mode == "bar":
                self.bar = tqdm(total=total, desc=stage, unit="", leave=True)
        if self.bar is not None:
            self.bar.total = total
            self.bar.update(done - self.bar.n)
        now = time.monotonic()
        if now - self.last >= PROGRESS_INTERVAL or done >= total:
            self.last = now
            self.emit("progress", stage=stage, done=done, total=total)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        self.stage = None


@contextmanager
def terminate_handling(state: dict):
    """While it is active, SIGTERM sets state['stop'] when state['training'] is true (the step in progress
    completes), sets the threading.Event state['cancel'] when there is one (a stage stops at its next check),
    and otherwise raises KeyboardInterrupt at once (an atomic write in progress is abandoned, its temporary file
    removed)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        if state.get("training"):
            state["stop"] = True
        elif state.get("cancel") is not None:
            state["cancel"].set()
        else:
            raise KeyboardInterrupt
    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)

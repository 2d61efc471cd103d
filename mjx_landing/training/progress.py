"""What a run reports while it works: progress lines with an ETA, compile time, and
TensorBoard scalars (the evaluation's scores are ``task.scores``')."""

import math
import sys
import time

import jax


def format_duration(seconds: float) -> str:
    seconds = int(max(seconds, 0))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


class CompileClock:
    """Adds up JAX's compile-time events while entered (a context manager) -- tracing,
    lowering, XLA (which includes reads from the persistent cache) -- and counts the
    programs built per function name, so that one built twice shows."""

    EVENTS = {
        "/jax/core/compile/jaxpr_trace_duration": "trace",
        "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
        "/jax/core/compile/backend_compile_duration": "xla",
        "/jax/compilation_cache/cache_retrieval_time_sec": "cache",
    }

    def __init__(self):
        self.seconds = dict.fromkeys(self.EVENTS.values(), 0.0)
        self.cache_hits = 0
        self.programs: dict[str, int] = {}  # function name -> XLA programs built for it

    def _on_duration(self, event, duration, fun_name=None, **_):
        key = self.EVENTS.get(event)
        if key is not None:
            self.seconds[key] += float(duration)
        if key == "xla":
            self.programs[str(fun_name)] = self.programs.get(str(fun_name), 0) + 1

    def _on_event(self, event, **_):
        if event == "/jax/compilation_cache/cache_hits":
            self.cache_hits += 1

    def __enter__(self):
        jax.monitoring.register_event_duration_secs_listener(self._on_duration)
        jax.monitoring.register_event_listener(self._on_event)
        return self

    def __exit__(self, *exc):
        jax.monitoring.unregister_event_duration_listener(self._on_duration)
        jax.monitoring.unregister_event_listener(self._on_event)
        return False

    @property
    def total(self) -> float:
        """Seconds spent building programs (the cache's reads are inside XLA's time)."""
        s = self.seconds
        return s["trace"] + s["lower"] + s["xla"]

    @property
    def built(self) -> int:
        """Programs built so far (compiled, or read from the persistent cache)."""
        return sum(self.programs.values())

    def summary(self) -> str:
        s = self.seconds
        return (f"{self.total:.1f} s compiling (XLA {s['xla']:.1f} s for {sum(self.programs.values())} "
                f"program(s), tracing and lowering {s['trace'] + s['lower']:.1f} s; {self.cache_hits} "
                f"read from the persistent cache in {s['cache']:.1f} s)")


class Progress:
    """Progress lines: one per ``interval`` seconds of training (steps/s, ETA, the training
    episodes that ended since the last line) and one per finished evaluation; every
    metric also goes to a TensorBoard ``writer`` when given.

    ``start``: the process's start (time.time()); ``elapsed_offset``: the run's elapsed
    seconds before this process (a resumed run).
    """

    def __init__(self, total_steps: int, start: float, interval: float, stream=sys.stdout,
                 elapsed_offset: float = 0.0, writer=None):
        self.total = total_steps
        self.start = start
        self.interval = interval
        self.stream = stream
        self.elapsed_offset = elapsed_offset
        self.writer = writer
        self._anchor = None  # (time, step) after the first training step: the ETA's base
        self._last = None  # (time, step) of the last training line
        self._episodes = {}  # sums over the training episodes since the last line

    def say(self, text: str) -> None:
        print(text, file=self.stream, flush=True)

    def elapsed(self, now: float | None = None) -> float:
        return self.elapsed_offset + (time.time() if now is None else now) - self.start

    def _head(self, step: int, now: float) -> str:
        rate = float("nan")
        if self._anchor is not None and step > self._anchor[1]:
            rate = (step - self._anchor[1]) / (now - self._anchor[0])
        eta = (self.total - step) / rate if math.isfinite(rate) and rate > 0 else float("nan")
        if step >= self.total:
            eta = 0.0
        frac = min(step / self.total, 1.0) if self.total else 1.0
        rate_text = f"{rate:,.0f}" if math.isfinite(rate) else "?"
        eta_text = format_duration(eta) if math.isfinite(eta) else "?"
        return (f"[{100 * frac:5.1f}%] step {step:,}/{self.total:,} | {rate_text} steps/s | "
                f"elapsed {format_duration(self.elapsed(now))} | ETA {eta_text}")

    def started(self, step: int, detail: str) -> None:
        """After the first training step of this process: the ETA counts from here."""
        now = time.time()
        self._anchor = self._last = (now, step)
        self.say(f"compiled: the first training step ended {now - self.start:.1f} s after the start; {detail}")

    def training(self, step: int, episodes: dict, losses: dict) -> None:
        """After every training step: ``episodes`` sums (and count "episodes") of the
        training episodes that ended in it."""
        for k, v in episodes.items():
            self._episodes[k] = self._episodes.get(k, 0.0) + float(v)
        now = time.time()
        if self._last is not None and now - self._last[0] < self.interval and step < self.total:
            return
        rate = (step - self._last[1]) / max(now - self._last[0], 1e-9) if self._last else float("nan")
        n = self._episodes.get("episodes", 0.0)
        mean = lambda k: self._episodes.get(k, math.nan) / n if n else math.nan
        what = (f"training episodes: success {100 * mean('landed'):.1f}%, reward {mean('sum_reward'):.2f}"
                if n else "training episodes: none ended yet")
        self.say(f"{self._head(step, now)} | {what}")
        self._scalars(step, {"training/sps": rate, "training/episodes": n,
                             **{f"training/episode_{k}": mean(k) for k in ("landed", "sum_reward", "length")},
                             **{f"training/{k}": float(v) for k, v in losses.items()}})
        self._last = (now, step)
        self._episodes = {}

    def evaluation(self, step: int, policy_step: int, row: dict, seconds: float) -> None:
        """A finished evaluation of the policy of ``policy_step``, seen at ``step``."""
        now = time.time()
        passed = ""
        if "eval/tasks_passed" in row:
            streak = ""
            if row.get("eval/confirmations", 1) > 1:
                streak = f" ({row['eval/passes_in_row']:.0f} of {row['eval/confirmations']:.0f} evaluations in a row)"
            passed = f"target met on {row['eval/tasks_passed']:.0f}/{row['eval/tasks']:.0f} tasks{streak}, "
        self.say(f"{self._head(step, now)} | eval of step {policy_step:,}: {passed}success "
                 f"{100 * row['eval/episode_landed']:.1f}% (worst task {100 * row['eval/worst_task_landed']:.1f}%, "
                 f"unseen {100 * row['eval/unseen/landed']:.1f}% of {row['eval/unseen/episodes']:.0f}), "
                 f"reward {row['eval/episode_reward']:.2f}, {row['eval/episodes']:.0f} episodes in {seconds:.1f} s")
        self._scalars(policy_step, row, flush=True)

    def _scalars(self, step: int, values: dict, flush: bool = False) -> None:
        if self.writer is None:
            return
        for k, v in values.items():
            if math.isfinite(v):
                self.writer.add_scalar(k, v, step)
        if flush:
            self.writer.flush()

"""
Runs the code blocks of a Markdown page (the README, the docs) as a reader would: in document order, in a fresh
working directory, the page's Python blocks in one interpreter session and its bash commands in a shell, at reduced
step counts. ``tests/test_docs.py`` runs every page through it; ``python tests/doc_examples.py PAGE.md`` runs one.

Fenced blocks: ``python`` runs; ``bash`` runs each command; a ``{code-block}`` with a ``:caption:`` that is a file
name is written to that file (a config or script that a later command uses); ``text`` (output) and ``{eval-rst}``
(directives) are not code. Any other language is refused, so that no block escapes the runner unnoticed.
"""

import argparse
import dataclasses
import json
import os
import pathlib
import re
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

from browser import launch_chromium  # (tests/: this file's folder)

#: Every ``learn()`` of a page's Python blocks stops after this many steps (pages show realistic budgets)
MAX_LEARN_STEPS = 300
#: The teaching page's frame rate in the runner (a person's 10 frames a second would make a page take minutes)
TEACHING_FPS = 50
#: Seconds one block may take
BLOCK_TIMEOUT = 600

#: What the bash commands of a page run with instead, so that a page runs in seconds: (pattern, replacement)
REDUCTIONS: tuple[tuple[str, str], ...] = (
    (r"--steps[ =]\d[\d_]*", "--steps 300"),
    (r"--feedback-steps[ =]\d[\d_]*", "--feedback-steps 100"),
    (r"--scale[ =](demo|paper)\b", "--scale smoke"),
    (r"--n-trials[ =]\d+", "--n-trials 2"),
    (r"--fps[ =]\d+", f"--fps {TEACHING_FPS}"),
    (r"\s--address[ =]auto\b", ""),  # no Ray cluster to join in a test: a local instance
)
#: rl-zoo3's ``train`` takes its step count from ``-n``
ZOO_TRAIN = re.compile(r"sb3_policy_shaping\.zoo\s+train\b")

#: Commands a test cannot run, each with how it is checked instead (tests/test_docs.py)
NOT_RUN: tuple[tuple[str, str], ...] = (
    (r"^make (demo|test|docs)\b", "the README's commands: CI runs `make test`; test_docs checks the targets with make -n"),
    (r"^(\S*/)?(python -m )?pip install\b", "installs: test_docs checks that every extra named exists"),
    (r"^git clone\b", "needs the network: the install page's clone URL is checked by test_docs"),
    (r"^(cd|source|python3? -m venv)\b", "part of an install (the runner has its own working directory)"),
    (r"^(\S*/)?(tensorboard|jupyter)\b", "a server that runs until stopped"),
)

TEACHING_ADDRESS = re.compile(r"(http://127\.0\.0\.1:\d+/\?token=[A-Za-z0-9_\-]+)")
FENCE = re.compile(r"^(?P<indent> *)(?P<fence>`{3,})(?P<info>[^`]*)$")
CODE_LANGUAGES = {"python", "bash"}
NOT_CODE = {"text", "{eval-rst}", "{toctree}", "{include}", "{note}", "{warning}", "{math}"}


@dataclasses.dataclass
class Block:
    """One fenced block of a page."""

    language: str
    code: str
    line: int  # of the opening fence, 1-based
    caption: str | None = None


def blocks_of(path: pathlib.Path) -> list[Block]:
    """The fenced blocks of a Markdown page, with their language (``{code-block} yaml`` -> ``yaml``) and caption."""
    blocks: list[Block] = []
    lines = path.read_text().splitlines()
    i = 0
    while i < len(lines):
        opening = FENCE.match(lines[i])
        if not opening:
            i += 1
            continue
        fence, info = opening["fence"], opening["info"].strip()
        body: list[str] = []
        j = i + 1
        while j < len(lines) and not re.match(rf"^ *`{{{len(fence)},}}\s*$", lines[j]):
            body.append(lines[j])
            j += 1
        if j == len(lines):
            raise ValueError(f"{path}:{i + 1}: a fenced block that never closes")
        words = info.split()
        language = words[0] if words else ""
        caption = None
        if language == "{code-block}":
            language = words[1] if len(words) > 1 else ""
            while body and body[0].startswith(":"):
                option, _, value = body.pop(0)[1:].partition(":")
                if option.strip() == "caption":
                    caption = value.strip()
            while body and not body[0].strip():
                body.pop(0)
        blocks.append(Block(language, "\n".join(body) + "\n", i + 1, caption))
        i = j + 1
    return blocks


def commands_of(code: str) -> Iterator[str]:
    """The commands of a bash block: ``\\`` continuations joined, comments and blank lines dropped."""
    joined = re.sub(r"\\\n\s*", " ", code)
    for line in joined.splitlines():
        command = re.sub(r"(^|\s)#.*$", "", line).strip()
        if command:
            yield command


def reduced(command: str) -> str:
    """The command at the runner's reduced scale."""
    for pattern, replacement in REDUCTIONS:
        command = re.sub(pattern, replacement, command)
    if ZOO_TRAIN.search(command) and not re.search(r"\s-n\s", command):
        command += f" -n {MAX_LEARN_STEPS}"
    if TRAIN_ORACLE.search(command):
        command += " --eval-episodes 2"  # (an evaluation every tenth of the 300 steps: short ones)
    return command


#: ``train-oracle``: reduced to 300 steps it trains no oracle, and says so (exit status 1, "NOT an oracle"): that is
#: what it must do, and the page's next blocks read the files it wrote all the same
TRAIN_ORACLE = re.compile(r"(train-oracle|teachers\.train_oracle)\b")


def expected_failure(command: str, returncode: int, output: str) -> bool:
    """Whether a reduced command's failure is the right answer to the reduction (see ``TRAIN_ORACLE``)."""
    return bool(TRAIN_ORACLE.search(command)) and returncode == 1 and "NOT an oracle" in output


def not_run_reason(command: str) -> str | None:
    """Why a command is not run (None: it is run)."""
    for pattern, reason in NOT_RUN:
        if re.search(pattern, command):
            return reason
    return None


class TeachingPageVisitor:
    """Reads a process's output as it comes; when it prints a teaching address, a headless Chromium opens the page
    and presses keys (right, wrong, advice) until the process ends, as a person at the page would."""

    def __init__(self, stream: Any, echo: Callable[[str], None]) -> None:
        self.output: list[str] = []
        self.presses = 0
        self.stopped = threading.Event()
        self._visits: list[threading.Thread] = []
        self._reader = threading.Thread(target=self._read, args=(stream, echo), daemon=True)
        self._reader.start()

    def _read(self, stream: Any, echo: Callable[[str], None]) -> None:
        for line in iter(stream.readline, ""):
            self.output.append(line)
            echo(line)
            address = TEACHING_ADDRESS.search(line)
            if address:
                visit = threading.Thread(target=self._visit, args=(address[1],), daemon=True)
                visit.start()
                self._visits.append(visit)

    def _visit(self, address: str) -> None:
        from playwright.sync_api import sync_playwright

        with sync_playwright() as playwright:
            browser = launch_chromium(playwright)
            try:
                page = browser.new_page()
                page.goto(address)
                keys = ("g", "b", "ArrowRight", "0")
                while not self.stopped.is_set():
                    try:
                        page.keyboard.press(keys[self.presses % len(keys)])
                    except Exception:  # the page closed with the server: training ended
                        break
                    self.presses += 1
                    self.stopped.wait(0.15)
            finally:
                browser.close()

    def finish(self) -> str:
        self._reader.join(timeout=30)
        self.stopped.set()
        for visit in self._visits:
            visit.join(timeout=30)
        return "".join(self.output)


def child_environment() -> dict[str, str]:
    environment = dict(os.environ)
    environment["PATH"] = f"{pathlib.Path(sys.executable).parent}{os.pathsep}{environment.get('PATH', '')}"
    environment.setdefault("MUJOCO_GL", "egl")
    environment["PYTHONUNBUFFERED"] = "1"
    environment["OMP_NUM_THREADS"] = "1"
    return environment


class PythonSession:
    """One interpreter in which the page's Python blocks run one after the other (``--worker`` mode of this file)."""

    def __init__(self, cwd: pathlib.Path, echo: Callable[[str], None]) -> None:
        results_read, results_write = os.pipe()
        self.process = subprocess.Popen(
            [sys.executable, __file__, "--worker", str(results_write)],
            cwd=cwd,
            env=child_environment(),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            bufsize=0,
            pass_fds=(results_write,),
        )
        os.close(results_write)
        self._results = results_read
        self._pending = b""
        self.echo = echo

    def run(self, code: str, name: str) -> tuple[bool, str]:
        """Runs one block; returns whether it succeeded and its output (with the traceback where it failed)."""
        import select

        assert self.process.stdin is not None and self.process.stdout is not None
        lines = _LineQueue()
        visitor = TeachingPageVisitor(lines, self.echo)
        self.process.stdin.write((json.dumps({"code": code, "name": name}) + "\n").encode())
        self.process.stdin.flush()
        output_fd, reply = self.process.stdout.fileno(), b""
        deadline = time.monotonic() + BLOCK_TIMEOUT
        while not reply.endswith(b"\n") and time.monotonic() < deadline:
            ready = select.select([output_fd, self._results], [], [], 1.0)[0]
            if output_fd in ready:
                chunk = os.read(output_fd, 65536)
                if not chunk and not reply:  # the interpreter died
                    break
                self._feed(chunk, lines)
            if self._results in ready:
                chunk = os.read(self._results, 65536)
                if not chunk:
                    break
                reply += chunk
        while select.select([output_fd], [], [], 0.2)[0]:  # what it printed last
            chunk = os.read(output_fd, 65536)
            if not chunk:
                break
            self._feed(chunk, lines)
        self._feed(b"\n" if self._pending else b"", lines)
        lines.close()
        output = visitor.finish()
        if not reply.endswith(b"\n"):
            self.close()
            return False, output + f"\n(the block did not end within {BLOCK_TIMEOUT} s, or the interpreter died)"
        result = json.loads(reply)
        return result["ok"], output + result.get("traceback", "")

    def _feed(self, chunk: bytes, lines: "_LineQueue") -> None:
        *complete, self._pending = (self._pending + chunk).split(b"\n")
        for line in complete:
            lines.put(line.decode(errors="replace") + "\n")

    def close(self) -> None:
        if self.process.stdin:
            self.process.stdin.close()
        try:
            self.process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.process.kill()
        os.close(self._results)


class _LineQueue:
    """A stream of lines fed by another thread (readline blocks until a line or close)."""

    def __init__(self) -> None:
        self._lines: list[str] = []
        self._ready = threading.Condition()
        self._closed = False

    def put(self, line: str) -> None:
        with self._ready:
            self._lines.append(line)
            self._ready.notify()

    def close(self) -> None:
        with self._ready:
            self._closed = True
            self._ready.notify()

    def readline(self) -> str:
        with self._ready:
            while not self._lines and not self._closed:
                self._ready.wait()
            return self._lines.pop(0) if self._lines else ""


def run_command(command: str, cwd: pathlib.Path, echo: Callable[[str], None]) -> tuple[bool, str]:
    process = subprocess.Popen(
        ["bash", "-c", command],
        cwd=cwd,
        env=child_environment(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    visitor = TeachingPageVisitor(process.stdout, echo)
    try:
        process.wait(timeout=BLOCK_TIMEOUT)
    except subprocess.TimeoutExpired:
        process.kill()
        return False, visitor.finish() + f"\n(the command did not end within {BLOCK_TIMEOUT} s)"
    output = visitor.finish()
    if process.returncode == 0 or expected_failure(command, process.returncode, output):
        return True, output
    return False, output + f"\n(exit {process.returncode})"


@dataclasses.dataclass
class PageResult:
    ran: list[str]
    skipped: list[tuple[str, str]]


def run_page(
    path: pathlib.Path, workdir: pathlib.Path | None = None, echo: Callable[[str], None] = lambda _: None
) -> PageResult:
    """Runs a page's blocks in document order; raises ``AssertionError`` (with the output) at the first that fails."""
    own_dir = workdir is None
    workdir = pathlib.Path(tempfile.mkdtemp(prefix="doc_examples_")) if workdir is None else workdir
    result = PageResult([], [])
    session: PythonSession | None = None
    try:
        for block in blocks_of(path):
            where = f"{path}:{block.line}"
            if block.caption:
                if "/" in block.caption or not re.fullmatch(r"[\w.\-]+", block.caption):
                    raise AssertionError(f"{where}: the caption {block.caption!r} is not a file name")
                (workdir / block.caption).write_text(block.code)
                result.ran.append(f"{where}: wrote {block.caption}")
                continue
            if block.language in NOT_CODE or block.language.startswith("{"):
                continue
            if block.language not in CODE_LANGUAGES:
                raise AssertionError(f"{where}: a ```{block.language} block, which the runner cannot run")
            if block.language == "python":
                session = session or PythonSession(workdir, echo)
                echo(f"--- {where} (python)\n")
                ok, output = session.run(block.code, where)
                if not ok:
                    raise AssertionError(f"{where}: the block failed:\n{output}")
                result.ran.append(f"{where}: python")
                continue
            for command in commands_of(block.code):
                reason = not_run_reason(command)
                if reason:
                    result.skipped.append((command, reason))
                    continue
                command = reduced(command)
                echo(f"--- {where}: $ {command}\n")
                ok, output = run_command(command, workdir, echo)
                if not ok:
                    raise AssertionError(f"{where}: `{command}` failed:\n{output}")
                result.ran.append(f"{where}: {command}")
    finally:
        if session is not None:
            session.close()
        if own_dir:
            import shutil

            shutil.rmtree(workdir, ignore_errors=True)
    return result


def worker(results_fd: int) -> None:
    """The interpreter of a page's Python blocks: reduced ``learn()``, one torch thread; blocks come on stdin."""
    import traceback

    import torch
    from stable_baselines3.common.base_class import BaseAlgorithm

    torch.set_num_threads(1)
    setup_learn = BaseAlgorithm._setup_learn

    def reduced_setup_learn(self: Any, total_timesteps: int, *args: Any, **kwargs: Any) -> Any:
        return setup_learn(self, min(int(total_timesteps), MAX_LEARN_STEPS), *args, **kwargs)

    BaseAlgorithm._setup_learn = reduced_setup_learn  # type: ignore[method-assign]
    from sb3_policy_shaping.human import HumanFeedbackCallback

    human_init = HumanFeedbackCallback.__init__

    def faster_page(self: Any, *args: Any, **kwargs: Any) -> None:
        human_init(self, *args, **kwargs)
        self.fps = self.current_fps = max(self.fps, TEACHING_FPS)

    HumanFeedbackCallback.__init__ = faster_page  # type: ignore[method-assign]
    namespace: dict[str, Any] = {"__name__": "__main__"}
    results = os.fdopen(results_fd, "w")
    for line in sys.stdin:
        request = json.loads(line)
        reply: dict[str, Any] = {"ok": True}
        try:
            exec(compile(request["code"], request["name"], "exec"), namespace)
        except BaseException:
            reply = {"ok": False, "traceback": traceback.format_exc()}
        sys.stdout.flush()
        sys.stderr.flush()
        results.write(json.dumps(reply) + "\n")
        results.flush()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("pages", nargs="*", type=pathlib.Path)
    parser.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker is not None:
        worker(args.worker)
        return
    for page in args.pages:
        start = time.monotonic()
        result = run_page(page, echo=lambda text: print(text, end="", flush=True))
        for command, reason in result.skipped:
            print(f"(not run: `{command}`: {reason})")
        print(f"=== {page}: {len(result.ran)} blocks or commands ran in {time.monotonic() - start:.0f} s")


if __name__ == "__main__":
    main()

"""Live recognition from a pose stream: one JSON decision per frame (docs/realtime.md).

    python -m experiments.recognize CONFIG --stdin              # frame messages on stdin
    python -m experiments.recognize CONFIG --tcp 7878           # the same over TCP, 127.0.0.1 only
    python -m experiments.recognize CONFIG --openpose-dir DIR   # follow OpenPose --write_json output
    python -m experiments.recognize CONFIG --video FILE [--annotate OUT.mp4]   # MediaPipe Holistic
    python -m experiments.recognize CONFIG --webcam 0

CONFIG is a recognition config (``jaxshift.stream.RecognitionConfig``; ``experiments.fusion_search``
writes ``recognition.yaml``). Decisions go to stdout, one JSON object per line; progress, skipped
source files and the closing summary to stderr. SIGINT or SIGTERM stops any mode cleanly.

Wire protocol (stdin and TCP): newline-delimited JSON. The server first sends a ``hello`` (class
names, networks, window); then every line it reads gets exactly one answer, in order: a
``decision``, or an ``error`` (the line is skipped, the window is unchanged). A ``{"type": "reset"}``
line empties the window. Each TCP client has its own window. Blank lines are ignored.
"""

from __future__ import annotations

import argparse
import asyncio
import inspect
import json
import signal
import statistics
import sys
import threading
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence, TextIO

from jaxshift import tuning
from jaxshift.config import ConfigError, parse_overrides

HOST = "127.0.0.1"
# Longest accepted message line; a 39-joint frame is about 2-3 KiB.
MAX_LINE_BYTES = 1 << 20


@dataclass
class Tally:
    """What a run answered: frames decided or unknown, error answers, and the decisions' latencies."""

    decided: int = 0
    unknown: int = 0
    errors: int = 0
    clients: int = 0
    latencies: list[float] = field(default_factory=list)

    def count(self, answer: dict[str, Any]) -> None:
        if answer["type"] == "error":
            self.errors += 1
        elif answer["type"] == "decision":
            self.decided += answer["label"] != "unknown"
            self.unknown += answer["label"] == "unknown"
            if len(self.latencies) < 100_000:  # bounded: a long run keeps memory flat
                self.latencies.append(answer["latency_ms"])

    def summary(self) -> str:
        latency = (f"; latency median {statistics.median(self.latencies):.2f} ms, max {max(self.latencies):.2f} ms"
                   if self.latencies else "")
        clients = f"{self.clients} clients, " if self.clients else ""
        return (f"{clients}{self.decided + self.unknown} frames: {self.decided} decided, {self.unknown} unknown, "
                f"{self.errors} errors answered{latency}")


def error_message(line: int, error: str, message: Any = None) -> dict[str, Any]:
    answer: dict[str, Any] = {"type": "error", "line": line, "error": error}
    if isinstance(message, dict) and "id" in message:
        answer["id"] = message["id"]
    return answer


def _refuse_constant(name: str) -> Any:
    # Python's json reads NaN and Infinity, which JSON does not have (and which could not be echoed back).
    raise ValueError(f"not JSON: {name} is not a JSON number; send finite numbers (null for a joint not seen)")


def answer_line(live: Any, text: str, line: int) -> dict[str, Any] | None:
    """The answer to one protocol line (None for a blank one): a decision, a reset, or an error."""
    from jaxshift.stream import ProtocolError, frame_from_message

    if not text.strip():
        return None
    try:
        message = json.loads(text, parse_constant=_refuse_constant)
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        return error_message(line, f"not JSON: {error}")
    except ValueError as error:
        return error_message(line, str(error))
    if isinstance(message, dict) and message.get("type") == "reset":
        live.reset()
        return {"type": "reset", "line": line} | ({"id": message["id"]} if "id" in message else {})
    try:
        frame = frame_from_message(message)
        answer = live.push(frame).to_dict()
    except (ProtocolError, ValueError) as error:
        return error_message(line, str(error), message)
    answer["line"] = line
    if "id" in message:
        answer["id"] = message["id"]
    return answer


def _dumps(answer: dict[str, Any]) -> str:
    # allow_nan=False: the protocol is strict JSON (the scores are always finite).
    return json.dumps(answer, allow_nan=False, separators=(",", ":"))


# ----------------------------------------------------------------------------------- stdin


def serve_stdin(recogniser: Any, stdin: TextIO, stdout: TextIO, tally: Tally) -> None:
    """Answer every line of ``stdin`` on ``stdout`` until end of input."""
    from jaxshift.stream import hello_message

    live = recogniser.stream()
    print(_dumps(hello_message(recogniser)), file=stdout, flush=True)
    for number, text in enumerate(stdin, start=1):
        answer = answer_line(live, text, number)
        if answer is not None:
            tally.count(answer)
            print(_dumps(answer), file=stdout, flush=True)


# ------------------------------------------------------------------------------------- TCP


async def serve_tcp(recogniser: Any, port: int, stop: asyncio.Event, tally: Tally,
                    ready: Callable[[int], None] = lambda port: None) -> None:
    """Serve ``127.0.0.1:port`` (0: any free port, given to ``ready``) until ``stop`` is set.

    Each client gets its own window; its lines are answered in order. Decisions run on this event
    loop's thread, one at a time and the clients in turn, so clients never share a window or a
    half-made decision; a client that stops reading stalls only itself.
    """
    from jaxshift.stream import hello_message

    hello = (_dumps(hello_message(recogniser)) + "\n").encode()
    clients: set[asyncio.Task] = set()

    async def client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        clients.add(asyncio.current_task())
        tally.clients += 1
        live = recogniser.stream()
        try:
            writer.write(hello)
            await writer.drain()
            number = 0
            while True:
                try:
                    raw = await reader.readline()
                except ValueError:  # longer than MAX_LINE_BYTES; asyncio has dropped what it buffered
                    number += 1
                    answer: dict[str, Any] | None = error_message(number, f"line longer than {MAX_LINE_BYTES} bytes")
                else:
                    if not raw:
                        break
                    number += 1
                    answer = answer_line(live, raw.decode("utf-8", errors="replace"), number)
                if answer is not None:
                    tally.count(answer)
                    writer.write((_dumps(answer) + "\n").encode())
                    await writer.drain()
                # A client with many lines buffered would otherwise keep the loop: take turns, a line each.
                await asyncio.sleep(0)
        except (ConnectionError, asyncio.CancelledError):
            pass
        finally:
            clients.discard(asyncio.current_task())
            writer.close()

    server = await asyncio.start_server(client, HOST, port, limit=MAX_LINE_BYTES)
    ready(server.sockets[0].getsockname()[1])
    async with server:
        await stop.wait()
        server.close()
        for task in list(clients):
            task.cancel()
        await asyncio.gather(*clients, return_exceptions=True)


# ----------------------------------------------------------------------------- live sources


def decide_frame(live: Any, frame: Any, number: int, stdout: TextIO, tally: Tally) -> dict[str, Any]:
    """Decide on one frame of a live source and print the answer (a decision, or an error)."""
    try:
        answer = live.push(frame).to_dict() | {"frame": number}
    except ValueError as error:  # e.g. a source clock that went backwards
        answer = error_message(number, str(error))
    tally.count(answer)
    print(_dumps(answer), file=stdout, flush=True)
    return answer


def serve_frames(recogniser: Any, frames: Iterator[Any], stdout: TextIO, tally: Tally) -> None:
    """Decide on every frame of a live source until it ends."""
    live = recogniser.stream()
    for number, frame in enumerate(frames, start=1):
        decide_frame(live, frame, number, stdout, tally)


def _annotated_label(answer: dict[str, Any]) -> str:
    if answer["type"] != "decision":
        return "error"
    if answer["label"] == "unknown":
        return f"unknown ({answer['case']})"
    return f"{answer['label']} {answer['score']:.2f}"


def run_video(recogniser: Any, source: str | Path | int, options: dict[str, Any], annotate: Path | None,
              stdout: TextIO, tally: Tally, stop: threading.Event) -> None:
    """MediaPipe Holistic on a video or webcam, a decision per image; with ``annotate``, the images
    with skeleton and decision are written there too."""
    from data_tools import live_sources

    live = recogniser.stream()
    labels: dict[int, str] = {}
    seconds: list[float] = []
    found = 0

    def decided() -> Iterator[Any]:
        nonlocal found
        for sample in live_sources.video_samples(source, stop=stop, **options):
            found += "body" in sample.found
            seconds.append(sample.seconds)
            labels[sample.index] = _annotated_label(decide_frame(live, sample.frame, sample.index + 1, stdout, tally))
            yield sample

    if annotate is not None:
        written = live_sources.annotate_video(decided(), annotate, label_of=lambda sample: labels.pop(sample.index))
        print(f"wrote {written} annotated images to {annotate}", file=sys.stderr)
    else:
        for _ in decided():
            pass
    if seconds:
        print(f"video: {len(seconds)} images, a body found in {found}; Holistic {1000 * statistics.median(seconds):.1f} "
              f"ms per image (median)", file=sys.stderr)


# ------------------------------------------------------------------------------------- main


@contextmanager
def _stop_on_signals(stop: Callable[[], None]) -> Iterator[None]:
    """SIGINT and SIGTERM call ``stop`` while inside; the previous handlers come back after."""
    previous = {number: signal.signal(number, lambda *_: stop()) for number in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)


class _Interrupted(Exception):
    """Raised by the signal handler in the blocking (stdin) mode."""


def _interrupt() -> None:
    raise _Interrupted


def _source_options(texts: Sequence[str], source: Callable[..., Any]) -> dict[str, Any]:
    """``--source-set key=value`` (value as YAML; ``a.b=v`` gives ``a={b: v}``) -> keyword arguments
    of the live source ``source``; a name it does not take is an error before anything compiles."""
    options = parse_overrides(texts)
    try:
        inspect.signature(source).bind_partial(None, **options)
    except TypeError as error:
        raise ConfigError(f"--source-set: {error}; see help(data_tools.live_sources.{source.__name__})") from None
    return options


def _live_source(args: argparse.Namespace) -> Callable[..., Any] | None:
    """The data_tools.live_sources function the chosen mode reads frames with (None: stdin or TCP)."""
    if args.openpose_dir is None and args.video is None and args.webcam is None:
        return None
    from data_tools import live_sources

    return live_sources.follow_openpose_dir if args.openpose_dir is not None else live_sources.video_samples


def main(argv: Sequence[str] | None = None, *, stdin: TextIO | None = None, stdout: TextIO | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.recognize", description=__doc__.splitlines()[0])
    parser.add_argument("config", type=Path, help="recognition config YAML (fusion_search writes recognition.yaml)")
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--stdin", action="store_true", help="frame messages on stdin, answers on stdout")
    where.add_argument("--tcp", type=int, metavar="PORT", help=f"serve the protocol on {HOST}:PORT (0: any free port)")
    where.add_argument("--openpose-dir", type=Path, metavar="DIR", help="follow a folder OpenPose --write_json fills")
    where.add_argument("--video", type=Path, metavar="FILE", help="MediaPipe Holistic on a video file (video extra)")
    where.add_argument("--webcam", type=int, metavar="N", help="MediaPipe Holistic on webcam N (video extra)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a recognition config value, e.g. --set smoothing=0.5 (repeatable)")
    parser.add_argument("--source-set", action="append", default=[], metavar="KEY=VALUE",
                        help="an option of the live source, e.g. --source-set variant=3d or fps=15 "
                             "(data_tools.live_sources; repeatable)")
    parser.add_argument("--idle-seconds", type=float, metavar="S",
                        help="--openpose-dir: stop after S seconds without a new frame (default: follow forever)")
    parser.add_argument("--annotate", type=Path, metavar="OUT",
                        help="--video/--webcam: also write the images with skeleton and decision (.mp4 or .avi)")
    parser.add_argument("--cpu-devices", type=int, metavar="N",
                        help="CPU-only tuning: one JAX CPU device per core, N of them (at most 3 are used by "
                             "body_left_right), and XLA's helper threads on idle cores only "
                             "(docs/tuning.md); default: JAX's own devices, threads untouched")
    args = parser.parse_args(argv)
    stdin = stdin if stdin is not None else sys.stdin
    stdout = stdout if stdout is not None else sys.stdout
    if args.annotate is not None and args.video is None and args.webcam is None:
        parser.error("--annotate needs --video or --webcam")
    if args.idle_seconds is not None and args.openpose_dir is None:
        parser.error("--idle-seconds needs --openpose-dir")

    if args.cpu_devices is not None:
        if args.cpu_devices < 1:
            parser.error("--cpu-devices must be >= 1")
        for line in tuning.configure(cpu_devices=args.cpu_devices).skipped:
            print(f"note: --cpu-devices had no effect ({line})", file=sys.stderr)
    from jaxshift.stream import Recogniser, load_config

    try:
        source_function = _live_source(args)
        options = _source_options(args.source_set, source_function) if source_function is not None else {}
        config = load_config(args.config, parse_overrides(args.set) or None)
        recogniser = Recogniser(config, idle_helper_threads=args.cpu_devices is not None)
    except (ConfigError, ValueError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"recognise: {config.combine} over {', '.join(f'{n} ({g})' for n, g in recogniser.groups.items())}, "
          f"T={recogniser.frames}, on {', '.join(str(d) for d in recogniser.devices)}, compiled in "
          f"{recogniser.compile_seconds:.1f} s", file=sys.stderr, flush=True)
    tally = Tally()
    stop = threading.Event()
    try:
        if args.stdin:
            with _stop_on_signals(_interrupt):
                try:
                    serve_stdin(recogniser, stdin, stdout, tally)
                except _Interrupted:
                    print("interrupted: stopping", file=sys.stderr)
        elif args.tcp is not None:
            asyncio.run(_serve_tcp_until_signal(recogniser, args.tcp, tally))
        else:
            with _stop_on_signals(stop.set):
                if args.openpose_dir is not None:
                    frames = source_function(args.openpose_dir, stop=stop, idle_seconds=args.idle_seconds, **options)
                    serve_frames(recogniser, frames, stdout, tally)
                else:
                    source = args.webcam if args.webcam is not None else args.video
                    run_video(recogniser, source, options, args.annotate, stdout, tally, stop)
    except (ImportError, OSError, ValueError, TypeError) as error:  # a missing extra, a bad source or option
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(tally.summary(), file=sys.stderr)
    return 0


async def _serve_tcp_until_signal(recogniser: Any, port: int, tally: Tally) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for number in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(number, stop.set)

    def ready(bound: int) -> None:
        print(f"listening on {HOST}:{bound}", file=sys.stderr, flush=True)

    try:
        await serve_tcp(recogniser, port, stop, tally, ready)
    finally:
        for number in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(number)
    print("stopped: signal received", file=sys.stderr)


if __name__ == "__main__":
    from experiments import cli

    raise SystemExit(cli.run(main))

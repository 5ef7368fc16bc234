"""``--engine auto``: measure the engines that make sense on this CPU, run the fastest that passes.

At the first open of a file, :func:`open_auto` measures each candidate (:func:`candidates`) on the
pairs the export stored (:mod:`deepfusenet.runtime.parity_pairs`): its parity, on the same bar as
an explicit engine's (:func:`deepfusenet.runtime.engines.check_pairs`), and its time per call
(median of :data:`TIMING_PASSES` passes over the stored pairs, after the check's pass warmed it
up). It runs the fastest that passes, prints one line with the decision and every candidate's
figures, and caches the decision (:mod:`deepfusenet.runtime.engine_decisions`), so a later open
with the same file, CPU and engine versions reuses it, still checking the chosen one on the stored
pairs (cheap) but not timing anything, and says so.

Candidates: onnxruntime on the given file; onnxruntime on the int8 file beside an fp32 one
(``X.int8.onnx``) or on the fp32 file beside an int8 one (``X.onnx``); where OpenVINO is
installed, OpenVINO fp32 (its f32 hint: an int8 file runs int8) on each of those files, and
OpenVINO bf16 on the fp32 file where the CPU has bf16 units (``--engine-precision bf16``: even
where it has not; ``fp32``: never). An int8 file refused on this CPU (its u8 x s8 kernels saturate
without VNNI / AMX) so falls back to the fp32 file beside it; when that file is absent, the open
is refused naming the file to export. Every way the run ends elsewhere than the given file's
fastest engine (a candidate refused, OpenVINO absent or not compiling) is one printed line and
:attr:`~deepfusenet.runtime.engines.EngineReport.fallback`.

A file without stored pairs (an export from before they were) cannot be measured: it runs on
onnxruntime, said and recorded; an int8 one is then checked on its first call against the fp32
file beside it (and falls back to it on a miss). TensorFlow-free.
"""

from __future__ import annotations

import statistics
import sys
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from deepfusenet.runtime import engine_decisions, engines, hardware, parity_pairs

#: timed passes over the stored pairs per candidate (after the check's pass)
TIMING_PASSES = 3


@dataclass(frozen=True)
class Candidate:
    """One engine x precision x file ``auto`` may run.

    Attributes
    ----------
    engine : ``"onnxruntime"`` or ``"openvino"``
    precision : the engine's precision setting, ``"fp32"`` or ``"bf16"`` (an int8 file computes
        int8 under ``fp32``)
    file : the ``.onnx`` file
    int8 : whether ``file`` is the int8 export
    """

    engine: str
    precision: str
    file: Path
    int8: bool

    @property
    def engine_precision(self) -> str:
        """What it computes in: ``fp32``, ``bf16``, ``int8`` or ``int8+bf16``."""
        if not self.int8:
            return self.precision
        return "int8" if self.precision == "fp32" else f"int8+{self.precision}"

    @property
    def label(self) -> str:
        return f"{self.engine} {self.engine_precision} ({self.file.name})"

    def as_dict(self) -> dict[str, Any]:
        return {
            "engine": self.engine,
            "precision": self.precision,
            "file": str(self.file),
            "int8": self.int8,
        }

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> Candidate:
        return cls(values["engine"], values["precision"], Path(values["file"]), values["int8"])


@dataclass
class Measured:
    """One candidate's figures: the parity verdict and time per call, or why it did not run.

    Attributes
    ----------
    candidate : the :class:`Candidate`
    startup_s : seconds to open it (None: it did not open)
    verdict : its :class:`~deepfusenet.runtime.engines.Verdict` on the stored pairs
    per_call_s : median seconds per call over the stored pairs (None: not timed, it missed)
    error : why it did not open (OpenVINO could not compile it), else None
    """

    candidate: Candidate
    startup_s: float | None = None
    verdict: engines.Verdict | None = None
    per_call_s: float | None = None
    error: str | None = None

    @property
    def passed(self) -> bool:
        return self.verdict is not None and self.verdict.passed

    def short(self) -> str:
        """``onnxruntime int8 (seg.int8.onnx) 1.23 ms/call pixel 99.98% ok``."""
        if self.error is not None:
            return f"{self.candidate.label} did not open"
        verdict = self.verdict
        figure = f"{verdict.kind} {verdict.share:.2%}"
        if not self.passed:
            return f"{self.candidate.label} MISS {figure}"
        ms = self.per_call_s * 1e3
        shown = f"{ms:.0f}" if ms >= 10 else f"{ms:.3g}"  # no 1.43e+03
        return f"{self.candidate.label} {shown} ms/call {figure} ok"

    def as_dict(self) -> dict[str, Any]:
        verdict = self.verdict
        return {
            **self.candidate.as_dict(),
            "engine_precision": self.candidate.engine_precision,
            "startup_s": self.startup_s,
            "parity_s": None if verdict is None else verdict.seconds,
            "agreement": None if verdict is None else round(verdict.share, 6),
            "agreement_kind": None if verdict is None else verdict.kind,
            "passed": self.passed,
            "per_call_s": self.per_call_s,
            "error": self.error,
        }


def candidates(
    path: Path,
    props: dict[str, str],
    *,
    precision: str | None,
    cpu: hardware.Cpu,
    have_openvino: bool,
) -> tuple[list[Candidate], list[str]]:
    """What ``auto`` measures for ``path`` on ``cpu`` (module docstring), and notes on what it
    leaves out (OpenVINO absent: printed and recorded as a fallback).

    Parameters
    ----------
    path : the given ``.onnx`` file
    props : its metadata
    precision : ``--engine-precision`` (None: any; ``fp32``: no bf16; ``bf16``: bf16 even
        without bf16 units)
    cpu : :class:`deepfusenet.runtime.hardware.Cpu`
    have_openvino : whether OpenVINO is installed
    """
    given_int8 = engines.int8_file(props)
    files = [(path, given_int8)]
    sibling = engines.fp32_sibling(path) if given_int8 else engines.int8_sibling(path)
    if sibling is not None and sibling.is_file() and sibling != path:
        files.append((sibling, not given_int8))
    found = [Candidate("onnxruntime", "fp32", file, int8) for file, int8 in files]
    notes = []
    if not have_openvino:
        notes.append("openvino is not installed (pip install '.[openvino]')")
        return found, notes
    found += [Candidate("openvino", "fp32", file, int8) for file, int8 in files]
    bf16 = precision == "bf16" or (precision is None and cpu.bf16_units)
    if bf16:
        found += [Candidate("openvino", "bf16", file, int8) for file, int8 in files if not int8]
    return found, notes


def _time_per_call(session: Any, pairs: parity_pairs.StoredPairs) -> float:
    seconds = []
    for _ in range(TIMING_PASSES):
        started = time.perf_counter()
        for feeds in pairs.feeds:
            session.run(None, feeds)
        seconds.append((time.perf_counter() - started) / len(pairs.feeds))
    return round(statistics.median(seconds), 6)


def measure(
    candidate: Candidate,
    pairs: parity_pairs.StoredPairs,
    threshold: float,
    *,
    threads: int | None,
    cache_dir: Path | None,
    timed: bool = True,
    session: Any = None,
    startup_s: float | None = None,
) -> tuple[Measured, Any]:
    """Open ``candidate`` (or take ``session``, opened in ``startup_s``), check it on ``pairs``
    and (``timed``, when it passes) time it; its :class:`Measured` and session (None when it did
    not open)."""
    if session is None:
        started = time.perf_counter()
        try:
            session = engines.open_session(
                candidate.engine,
                candidate.precision,
                candidate.file,
                threads=threads,
                cache_dir=cache_dir,
            )
        except ValueError as error:
            return Measured(candidate, error=str(error)), None
        startup_s = time.perf_counter() - started
    result = Measured(candidate, startup_s=round(startup_s or 0.0, 4))
    result.verdict = engines.check_pairs(session, pairs, threshold)
    if result.passed and timed:
        result.per_call_s = _time_per_call(session, pairs)
    return result, session


def _refusal_note(result: Measured, props_of: dict[Path, dict[str, str]]) -> str:
    candidate = result.candidate
    if result.error is not None:
        return f"{candidate.engine} {candidate.engine_precision} did not open ({result.error})"
    verdict = result.verdict
    note = (
        f"{candidate.label} missed its stored pairs ({verdict.kind} agreement "
        f"{verdict.share:.2%}, bar {verdict.bar:.1%})"
    )
    if candidate.int8:
        advice = engines.miss_advice("int8", candidate.file, props_of.get(candidate.file, {}))
        note += f": {advice.split('; use ')[0]}"
    return note


def _wrap(session: Any, candidate: Candidate, report: engines.EngineReport, threads) -> Any:
    checked = engines.ParityCheckedSession(
        session, candidate.file, report, fall_back=False, threads=threads
    )
    checked.checked = True
    return checked


def _unmeasured(
    path: Path, session: Any, props: dict[str, str], startup: float, notes: list[str], threads
) -> tuple[Any, engines.EngineReport]:
    """A file without stored pairs: onnxruntime on it, said; an int8 one first-run checked
    against the fp32 file beside it."""
    precision = engines.engine_precision_of(props, "fp32")
    report = engines.EngineReport(
        "onnxruntime",
        precision,
        startup,
        "auto: the file stores no parity pairs, so no engine can be measured",
        requested="auto",
        file=str(path),
    )
    reference = engines.reference_for(path, props)
    why = notes + [
        f"{path} stores no parity pairs (an export from before they were; re-export it for "
        "auto to measure the engines)"
    ]
    report.fallback = f"auto: {'; '.join(why)}; running onnxruntime {precision}"
    print(f"engine: {report.fallback}", file=sys.stderr)
    if reference == path:
        if engines.int8_file(props):
            report.parity = f"unchecked: the int8 file {path} has no fp32 file beside it"
            print(f"engine parity: {report.parity}", file=sys.stderr)
        return session, report
    checked = engines.ParityCheckedSession(
        session, path, report, fall_back=True, threads=threads, reference_path=reference
    )
    return checked, report


def _no_candidate_passed(path: Path, props: dict[str, str], results: list[Measured]) -> ValueError:
    figures = "; ".join(result.short() for result in results)
    if engines.int8_file(props):
        sibling = engines.fp32_sibling(path)
        if sibling is None or not sibling.is_file():
            advice = engines.miss_advice("int8", path, props)
            name = sibling or "the fp32 file (export.py --out X.onnx, beside X.int8.onnx)"
            return ValueError(
                f"--engine auto: no engine reproduces the stored pairs of the int8 file {path} on "
                f"this CPU ({figures}); {advice.split('; use ')[0]}; and the fp32 file beside it, "
                f"{name}, is absent: export it (export.py writes it with the int8 copy) or "
                "re-export with --int8-scheme portable"
            )
    return ValueError(
        f"--engine auto: no engine reproduces the outputs export.py stored in {path} ({figures}); "
        "the file was altered or its export is broken: re-export it"
    )


def open_auto(
    path: Path,
    *,
    precision: str | None = None,
    threads: int | None = None,
    cache_dir: str | Path | None = None,
) -> tuple[Any, engines.EngineReport]:
    """The fastest session of ``path`` (or of the file beside it) that passes on this CPU.

    Parameters
    ----------
    path : the given ``.onnx`` file
    precision : ``--engine-precision`` (:func:`candidates`)
    threads : inference threads of every candidate
    cache_dir : OpenVINO's compiled-model cache; decisions go to ``cache_dir / auto_engine``
        (default ``~/.cache/deepfusenet/auto_engine``)

    Returns
    -------
    session : the chosen session, already checked on the stored pairs
    report : its :class:`~deepfusenet.runtime.engines.EngineReport`, ``auto`` holding the decision,
        every candidate's figures, whether it was cached and the decision file

    Raises
    ------
    ValueError
        The file is missing or does not load; no candidate passes (:func:`_no_candidate_passed`:
        for an int8 file without its fp32 file beside it, naming the file to export).
    """
    path = Path(path)
    started = time.perf_counter()
    given_session = engines.open_session("onnxruntime", "fp32", path, threads=threads)
    given_startup = time.perf_counter() - started
    props = dict(given_session.get_modelmeta().custom_metadata_map)
    cpu = hardware.read_cpu()
    found, notes = candidates(
        path, props, precision=precision, cpu=cpu, have_openvino=engines.openvino_installed()
    )
    pairs = parity_pairs.stored_pairs(props, source=str(path))
    if pairs is None:
        return _unmeasured(path, given_session, props, round(given_startup, 4), notes, threads)
    threshold = engines.operating_threshold(props)
    ov_cache = Path(cache_dir) if cache_dir is not None else None
    directory = engine_decisions.decisions_dir(cache_dir)
    files = sorted({candidate.file for candidate in found}, key=str)
    key = engine_decisions.decision_key(files, cpu, precision=precision, threads=threads)
    decision, status = engine_decisions.read_decision(directory, path, key)
    decision_path = engine_decisions.decision_file(directory, path)
    if decision is not None:
        chosen = Candidate.from_dict(decision["chosen"])
        reused, session = measure(
            chosen,
            pairs,
            threshold,
            threads=threads,
            cache_dir=ov_cache,
            timed=False,
            **(
                {"session": given_session, "startup_s": given_startup} if chosen == found[0] else {}
            ),
        )
        if reused.passed:
            line = (
                f"engine auto: {chosen.label}, reusing the decision cached in {decision_path} "
                f"(measured {decision['measured_at']}: {decision['line']}); parity checked again: "
                f"{reused.verdict.kind} {reused.verdict.share:.2%}"
            )
            print(line, file=sys.stderr)
            auto = {**decision, "cached": True, "cache_file": str(decision_path)}
            auto["measure_s"] = round(time.perf_counter() - started, 4)
            return _chosen(reused, session, auto, threads, line, decision.get("fallback"))
        status = f"the cached choice {chosen.label} now misses its stored pairs"
        print(f"engine auto: {status}; measuring again", file=sys.stderr)
    results: list[Measured] = []
    props_of: dict[Path, dict[str, str]] = {path: props}
    best: tuple[Measured, Any] | None = None
    for candidate in found:
        given = candidate == found[0]
        opened = {"session": given_session, "startup_s": given_startup} if given else {}
        result, session = measure(
            candidate, pairs, threshold, threads=threads, cache_dir=ov_cache, **opened
        )
        results.append(result)
        if session is not None:
            props_of.setdefault(candidate.file, dict(session.get_modelmeta().custom_metadata_map))
        if result.passed and (best is None or result.per_call_s < best[0].per_call_s):
            best = (result, session)
        del session
    if best is None:
        raise _no_candidate_passed(path, props, results)
    chosen_result, session = best
    refused = [_refusal_note(r, props_of) for r in results if not r.passed]
    figures = "; ".join(result.short() for result in results)
    summary = f"fastest passing of {len(results)} measured on this CPU ({cpu.line()}): {figures}"
    fallback = None
    if notes or refused:
        fallback = f"auto: {'; '.join(notes + refused)}; running {chosen_result.candidate.label}"
    decision = {
        "chosen": chosen_result.candidate.as_dict(),
        "candidates": [result.as_dict() for result in results],
        "line": summary,
        "fallback": fallback,
        "measured_at": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    written = engine_decisions.write_decision(directory, path, key, decision)
    line = (
        f"engine auto: {chosen_result.candidate.label}, {summary}; cached in {written} ({status})"
    )
    print(line, file=sys.stderr)
    auto = {**decision, "cached": False, "cache_file": str(written), "cache_status": status}
    auto["measure_s"] = round(time.perf_counter() - started, 4)
    return _chosen(chosen_result, session, auto, threads, line, fallback)


def _chosen(
    result: Measured, session: Any, auto: dict[str, Any], threads, line: str, fallback
) -> tuple[Any, engines.EngineReport]:
    candidate = result.candidate
    report = engines.EngineReport(
        candidate.engine,
        candidate.engine_precision,
        result.startup_s or 0.0,
        line.removeprefix("engine "),
        requested="auto",
        parity=result.verdict.line(f"{candidate.engine} {candidate.engine_precision}"),
        parity_s=result.verdict.seconds,
        file=str(candidate.file),
        auto=auto,
    )
    if fallback is not None:
        report.fallback = fallback
        print(f"engine: {fallback}", file=sys.stderr)
    return _wrap(session, candidate, report, threads), report

"""``highwayllm experiment``: the closed-loop experiment of the paper's Table I."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from sim.cli_args import (
    add_episode_options,
    add_parallel_options,
    add_recording_options,
    add_service_options,
    check_candidates,
    episode_config,
    parallelism,
    positive_int,
    read_recordings,
)

if TYPE_CHECKING:
    from rich.console import Console

    from sim.experiment.runner import ServiceTarget


def _modes(text: str) -> tuple[object, ...]:
    from sim.experiment.modes import Mode

    names = [t.strip() for t in text.split(",") if t.strip()]
    valid = [m.value for m in Mode]
    bad = [n for n in names if n not in valid]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"unknown mode(s) {bad or text!r}; choose from {', '.join(valid)}")
    return tuple(Mode(n) for n in names)


class ExperimentError(ValueError):
    """A user error of the experiment command (the CLI prints it as one line)."""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("experiment", help="run the closed-loop experiment (Table I) against the service",
                       description="Runs every mode on the same seeded held-out episodes through the "
                                   "planning service and writes the table, CSV/JSON and a report.")
    add_service_options(p, "base URL of a running planning service, or several separated by commas (spread "
                           "over the workers)")
    p.add_argument("--episodes", type=positive_int, default=10, help="episodes per mode (default %(default)s)")
    p.add_argument("--modes", type=_modes, default=None,
                   help="comma-separated modes (default: rl-idm,rl-llm-trajectory,rl-idm-llm-safety,idm,mobil)")
    p.add_argument("--seed", type=int, default=0, help="seed of the episode draw (default %(default)s)")
    add_recording_options(p, "heldout")
    add_episode_options(p, max_time_s=60.0)
    p.add_argument("--out", type=Path, default=Path("out/experiment"), help="output folder (default %(default)s)")
    p.add_argument("--timeout-s", type=float, default=30.0,
                   help="client read timeout per call [s] (default %(default)s)")
    p.add_argument("--no-figures", action="store_true", help="skip the report's figures and GIF")
    add_parallel_options(p)
    p.set_defaults(handler=_run)


def _service_urls(text: str) -> tuple[str, ...]:
    urls = tuple(u.strip().rstrip("/") for u in text.split(",") if u.strip())
    if not urls:
        raise ExperimentError(f"--service-url: no URL in {text!r}")
    return urls


def _check_services(target: ServiceTarget, console: Console) -> dict[str, object]:
    """Every URL of ``target`` answers /readyz with the same versions; those versions.

    A dead URL or two services running different models is one line naming the URL."""
    from client.http import HighwayError

    versions: dict[str, object] | None = None
    for i, url in enumerate(target.urls):
        try:
            with target.client(i) as client:
                ready = client.readyz()
        except HighwayError as exc:
            raise ExperimentError(f"planning service at {url} (--service-url, {i + 1} of {len(target.urls)}): "
                                  f"{exc} (start it with `highwayllm serve` or fix --service-url)") from exc
        console.print(f"service {url}: {'ready' if ready.ready else 'DEGRADED'} {ready.body}")
        v = dict(ready.body.get("versions", {}))
        if versions is not None and v != versions:
            raise ExperimentError(f"--service-url: {url} runs {v}, {target.urls[0]} runs {versions}; "
                                  "the episodes would mix models")
        versions = v
    return versions or {}


def _run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    from client.http import HighwayError
    from sim.experiment.modes import Mode
    from sim.experiment.report import write_report
    from sim.experiment.runner import EpisodeResult, ExperimentConfig, ServiceTarget, run_experiment
    from sim.experiment.table import summarise, table_rows, write_results
    from sim.journal import Journal, recordings_key
    from sim.parallel import WorkerDied

    recordings = read_recordings(args, "heldout")
    modes = args.modes or ExperimentConfig().modes
    episode = episode_config(args)
    check_candidates(recordings, episode)
    parallel = parallelism(args)
    config = ExperimentConfig(modes=modes, episodes=args.episodes, seed=args.seed, episode=episode,
                              figures=not args.no_figures)
    console = Console(width=160)  # Table I has six columns; a pipe gets 80 otherwise
    service = None
    llm = "none (no mode asked the service)"
    versions: dict[str, object] = {}
    if any(m.uses_service for m in modes):
        service = ServiceTarget(_service_urls(args.service_url), api_key=args.api_key, timeout_s=args.timeout_s)
        versions = _check_services(service, console)
        # Which LLM drove: the report says it beside the figures it produced.
        llm = (f"backend {versions.get('llm_backend', '?')}, model {versions.get('llm_model', '?')}, adapter "
               f"{versions.get('llm_adapter', 'none')}, weights {versions.get('llm_weights', 'n/a')}, prompt style "
               f"{versions.get('llm_prompt_style', '?')}")
    # Everything that decides the episodes' results; the service's URL and the workers do not.
    journal: Journal[EpisodeResult] = Journal(args.out / "journal", {
        "command": "experiment", "config": config, "recordings": recordings_key(recordings),
        "service_versions": versions}, fresh=args.no_resume)
    console.print(f"episodes: {parallel.describe()}; finished episodes saved in {journal.dir}")
    try:
        results = run_experiment(recordings, config, service, parallel, journal)
    except WorkerDied as exc:
        raise ExperimentError(f"{exc}; {len(journal.load())} finished episodes are saved in {journal.dir}: "
                              "run the same command again to resume") from exc
    except HighwayError as exc:
        raise ExperimentError(f"planning service at {args.service_url}: {exc} (start it with `highwayllm serve` "
                       "or pass --service-url)") from exc
    summaries = summarise(results)
    write_results(results, summaries, args.out)
    header, rows = table_rows(summaries)
    table = Table(title=f"Table I (measured; the paper's figure in brackets), seed {args.seed}, "
                        f"recordings {[r.recording_id for r in recordings]}, "
                        f"{'reactive' if episode.reactive else 'replayed'} traffic")
    for h in header:
        table.add_column(escape(h))
    for row in rows:
        table.add_row(*(escape(c) for c in row))
    console.print(table)
    for s in summaries:
        if s.shares:
            console.print(f"{s.mode.paper_label}: " + ", ".join(
                f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}" for k, v in s.shares.items()))
    report = write_report(results, summaries, recordings, args.out, figures=not args.no_figures,
                          meta={"service_url": args.service_url, "llm": llm, "seed": args.seed,
                                "traffic": "reactive (sim.reactive)" if episode.reactive else "replayed",
                                "episode start": (f"{episode.min_road_behind_m:g} m into the section"
                                                  if episode.min_road_behind_m else "the section's entry"),
                                "modes": [m.value for m in modes if isinstance(m, Mode)]})
    console.print(f"report: {report}")
    return 0

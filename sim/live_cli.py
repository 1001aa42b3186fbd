"""``highwayllm sim live``: the service drives one vehicle in a live SUMO motorway (``sim.live_sumo``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from sim.cli_args import add_service_options, positive_float, positive_int


def _modes(text: str) -> tuple[object, ...]:
    from sim.live_sumo import LIVE_MODES

    names = [t.strip() for t in text.split(",") if t.strip()]
    valid = [m.value for m in LIVE_MODES]
    bad = [n for n in names if n not in valid]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"unknown or unsupported mode(s) {bad or text!r} for live SUMO; "
                                         f"choose from {', '.join(valid)}")
    return tuple(m for m in LIVE_MODES if m.value in names)


def add_live_parser(ssub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from sim.data.families import FAMILIES

    live = ssub.add_parser("live", help="the service drives one vehicle in a live SUMO motorway (TraCI)",
                           description="Every other vehicle is SUMO's own (IDM, SL2015 lane changes), so the "
                                       "traffic reacts; each episode is a fresh SUMO run of a traffic family with "
                                       "its own seed. Prints Table I and writes episodes.csv / summary.json.")
    live.add_argument("--modes", type=_modes, default=None,
                      help="comma-separated: rl-idm, rl-idm-llm-safety, idm, mobil (default: rl-idm,mobil)")
    live.add_argument("--episodes", type=positive_int, default=5, help="episodes per mode (default %(default)s)")
    live.add_argument("--family", choices=sorted(FAMILIES), default="free",
                      help="traffic family of the SUMO scenario (default %(default)s)")
    live.add_argument("--seed", type=int, default=0, help="seed of the first episode's scenario (default 0)")
    live.add_argument("--max-time-s", type=positive_float, default=60.0,
                      help="ego driving time per episode [s] (default %(default)s)")
    live.add_argument("--continue-after-collision", action="store_true",
                      help="go on after a collision instead of ending the episode")
    add_service_options(live, "planning service for the rl-* modes")
    live.add_argument("--out", type=Path, default=Path("out/live"), help="output folder (default %(default)s)")
    live.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    import dataclasses

    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table
    from tqdm import tqdm

    from client.http import HighwayClient, HighwayError
    from sim.data.families import FAMILIES
    from sim.data.sumo import ScenarioConfig, sumo_available
    from sim.experiment.modes import Mode, baseline_driver, service_driver
    from sim.experiment.table import summarise, table_rows, write_results
    from sim.live_sumo import LiveConfig, run_live_episode

    if not sumo_available():
        raise ValueError("SUMO is not installed: pip install -e '.[sumo]'")
    modes = args.modes or (Mode.RL_IDM, Mode.MOBIL)
    scenario = dataclasses.replace(ScenarioConfig(**FAMILIES[args.family].settings),  # type: ignore[arg-type]
                                   duration_s=args.max_time_s + 20.0)
    config = LiveConfig(scenario=scenario, max_time_s=args.max_time_s,
                        stop_on_collision=not args.continue_after_collision)
    client = HighwayClient(args.service_url, api_key=args.api_key, timeout=30.0) \
        if any(m.uses_service for m in modes) else None
    results = []
    try:
        if client is not None:
            client.readyz()
        with tqdm(total=len(modes) * args.episodes, desc="live episodes", unit="ep") as bar:
            for mode in modes:
                driver = service_driver(mode, client) if mode.uses_service and client else baseline_driver(mode)
                for i in range(args.episodes):  # the same seeded scenarios for every mode
                    results.append(run_live_episode(driver, mode, config, seed=args.seed + i, index=i))
                    bar.update()
    except HighwayError as exc:
        raise ValueError(f"planning service at {args.service_url}: {exc} (start it with `highwayllm serve` "
                         "or pass --service-url)") from exc
    finally:
        if client is not None:
            client.close()
    summaries = summarise(results)
    write_results(results, summaries, args.out)
    header, rows = table_rows(summaries)
    table = Table(title=f"Live SUMO, family {args.family}, seeds {args.seed}..{args.seed + args.episodes - 1}, "
                        f"{args.max_time_s:g} s episodes: reactive traffic")
    for h in header:
        table.add_column(escape(h))
    for row in rows:
        table.add_row(*(escape(c) for c in row))
    Console(width=160).print(table)
    print(f"results: {args.out}/episodes.csv, {args.out}/summary.json")
    return 0

"""``mmpa bench paper``: the paper's experiments on the simulator, with its figures beside ours.

Per site (Site 1, Site 2, Site 2' = Site 2 with a speed bump): one connection to the
simulated robot, the valve task taught once, then N trials of park -> IPE -> adapt ->
execute and, on the same parked poses, the baselines ``replay`` (no compensation),
``single_shot`` (IPE with beta = 1, the first estimate accepted) and ``planar`` (a
perfect marker correcting x, y and yaw only). See :mod:`mmpa_bt.bench.paper_trials`
for a trial and :mod:`mmpa_bt.bench.paper_stats` for the figures. Alpha and beta are
the paper's (alpha 2 mm / 0.5 deg; beta 5, and 10 on Site 2').

Ablations (paper Appendix A): ``alpha`` (the five alphas of Tables A.1-A.3), ``beta``
(per site, Tables A.4-A.6) and ``scenes`` (A.0-A.3, B.0-B.3, Table A.7; A.0 / B.0 are
A.1 / B.1 registered without colour). A scene the simulator does not have is reported
as not available, never replaced by another.

Output in ``--out``: ``results.json``, ``tables.md``, PNG plots. Determinism: the
parking error of trial i is drawn from the site's distribution with a generator seeded
by (seed, trial, site); the world's noise streams are re-seeded per trial likewise; the
registration is seeded with ``seed``. Timings aside, the same seed gives the same figures.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mmpa_bt.bench.paper_stats import site_figures
from mmpa_bt.bench.paper_trials import (
    BASELINES,
    BENCH_SPEEDUP,
    SINGLE_SHOT_ALPHA,
    IPEVariant,
    SiteBench,
    trial_entropy,
)
from mmpa_bt.errors import ConfigurationError

SITES = ("site1", "site2", "site2p")
SCENES = ("A.0", "A.1", "A.2", "A.3", "B.0", "B.1", "B.2", "B.3")
ABLATIONS = ("alpha", "beta", "scenes")
#: the paper's settings (Section "IPE Performance")
ALPHA = (0.002, 0.5)
BETA = {"site1": 5, "site2": 5, "site2p": 10}
#: the scene of each site in the simulator's scene library (Site 2' is Site 2 with the speed bump)
SITE_SCENES = {"site1": "site1", "site2": "site2", "site2p": "site2"}
DEFAULT_TRIALS = 30
DEFAULT_SCENE_TRIALS = 10
#: paper Appendix A values when results.json is missing
_ALPHAS = ([0.001, 0.0015, 0.002, 0.0025, 0.003], [0.25, 0.375, 0.5, 0.625, 0.75])
_BETAS = {"site1": [3, 4, 5, 6, 7], "site2": [3, 4, 5, 6, 7], "site2p": [8, 9, 10, 11, 12]}


class BenchArgumentError(ConfigurationError, ValueError):
    """A bad --site / --ablation / --trials value (exit status 2)."""


# ----------------------------------------------------------------------------- worlds

@dataclass
class WorldChoice:
    """Which world config a bench connection uses and why."""

    path: Path | None               # world YAML (None = the demo world)
    overrides: dict[str, Any]       # top-level keys replaced (load_world_config(**overrides))
    scene: str                      # the scene actually simulated
    available: bool = True
    note: str | None = None
    use_color: bool = True          # register with colour (False: ICP, scenes A.0 / B.0)


def _named_world(name: str) -> tuple[Path, dict[str, Any]] | None:
    """(world file, overrides) of a world NAME the simulator knows (``site2p``, ``A.3``), else None.

    Uses drivers.sim.config's ``WORLD_FILES`` (name -> file under configs/sim) and
    ``ABLATION_SCENES`` (ablation.yaml with ``scene`` set); a bare ``configs/sim/<name>.yaml``
    also counts.
    """
    from drivers.sim import config as sim_config

    d = sim_config.CONFIGS_DIR / "sim"
    files = getattr(sim_config, "WORLD_FILES", {})
    if name in files:
        return d / files[name], {}
    if name in getattr(sim_config, "ABLATION_SCENES", ()):
        return d / "ablation.yaml", {"scene": name}
    if (d / f"{name}.yaml").is_file():
        return d / f"{name}.yaml", {}
    return None


def _try_world(path: Path | None, overrides: dict[str, Any]) -> tuple[Any | None, str | None]:
    """(WorldConfig, None) when ``path`` + ``overrides`` validate, else (None, the first problem)."""
    from drivers.sim.config import load_world_config

    try:
        return load_world_config(path, **overrides), None
    except (ValueError, FileNotFoundError) as exc:
        errors = getattr(exc, "errors", None)
        if callable(errors):
            e = errors()[0]
            return None, f"{'.'.join(str(x) for x in e['loc'])}: {e['msg']}"
        return None, str(exc).splitlines()[0]


def world_for_site(site: str, speedup: float) -> WorldChoice:
    """The world of a site: the simulator's named site world (``load_world_config("site2p")``);
    without one, the demo world with the site's parking preset, said so in a note."""
    base = {"speedup": speedup}
    named = _named_world(site)
    if named is not None:
        path, over = named
        cfg, problem = _try_world(path, {**over, **base})
        if cfg is None:
            raise ValueError(f"{path}: {problem}")
        return WorldChoice(path, {**over, **base}, str(cfg.scene), use_color=_use_color(cfg))
    over = {**base, "parking_error": {"preset": site}}
    cfg, problem = _try_world(None, over)
    if cfg is None:
        raise ValueError(f"the demo world with parking preset {site!r} does not load: {problem}")
    return WorldChoice(None, over, str(cfg.scene), use_color=_use_color(cfg),
                       note=f"no world named {site!r} in drivers/sim; this site ran on the {cfg.scene!r} scene "
                            f"with the site's parking-error preset")


def world_for_scene(scene: str, speedup: float) -> WorldChoice:
    """The world of an ablation scene (``load_world_config("A.3")``); ``available=False`` when missing."""
    over = {"speedup": speedup}
    named = _named_world(scene)
    if named is None:
        from drivers.sim import config as sim_config

        known = getattr(sim_config, "SCENE_NAMES", None)
        return WorldChoice(None, over, scene, available=False,
                           note=f"scene {scene!r} is not available in drivers/sim"
                                + (f" (scenes: {', '.join(known)})" if known else ""))
    path, extra = named
    cfg, problem = _try_world(path, {**extra, **over})
    if cfg is None:
        return WorldChoice(path, {**extra, **over}, scene, available=False, note=f"{path}: {problem}")
    return WorldChoice(path, {**extra, **over}, str(cfg.scene), use_color=_use_color(cfg))


def _use_color(world_cfg) -> bool:
    info = getattr(world_cfg, "scene_info", None)
    return bool(info.get("use_color", True)) if isinstance(info, dict) else True


def registration_config_for(use_color: bool, seed: int):
    """Registration settings of a run: the defaults, seeded; colourless (ICP) for scenes A.0 / B.0."""
    from mmpa_bt.registration import RegistrationConfig

    return RegistrationConfig(seed=int(seed), colored=bool(use_color))


# ----------------------------------------------------------------------------- running

Advance = Callable[[str], None]


def _run_trials(bench: SiteBench, variants: list[IPEVariant], trials: int, *, baselines: bool,
                advance: Advance, label: str) -> list[list[dict[str, Any]]]:
    """Trial records per variant (variant-major: every variant sees the same parked poses)."""
    out: list[list[dict[str, Any]]] = []
    for v in variants:
        recs = []
        for i in range(trials):
            rec = bench.trial(i, v, baselines=baselines)
            recs.append(rec)
            ok = "ok" if rec["ipe"]["success"] else rec["ipe"]["reason"]
            advance(f"{label} {v.key if len(variants) > 1 else ''} trial {i + 1}/{trials}: {ok}")
        out.append(recs)
    return out


def _noise_model(bench: SiteBench, world: WorldChoice) -> dict[str, Any]:
    reg = bench.registration_config
    return {"world_config": str(world.path) if world.path else "configs/sim/demo_world.yaml (default)",
            "world_overrides": world.overrides,
            "world": bench.world.config.model_dump(mode="json"),
            "registration": reg.model_dump(mode="json") if reg is not None else "defaults",
            "parking_draw": "per trial, numpy default_rng(SeedSequence([seed, trial, *ord(site/parking)])) "
                            "through the world's parking_error.draw(); the base parks exactly there",
            "world_reseed": "per trial, SeedSequence([seed, trial, *ord(site/world)]) for every world noise stream"}


def _site_block(bench: SiteBench, world: WorldChoice, variant: IPEVariant, recs: list[dict]) -> dict[str, Any]:
    figs = site_figures(recs)
    figs.update({"scene": world.scene, "world_note": world.note,
                 "alpha": {"translation_m": variant.alpha_translation_m, "rotation_deg": variant.alpha_rotation_deg},
                 "beta": variant.beta, "teach_seconds": bench.teach_seconds})
    return figs


def run_paper(sites: list[str], trials: int | None, seed: int, ablation: str | None, out: Path, *,
              advance: Advance | None = None, set_total: Callable[[int], None] | None = None,
              speedup: float = BENCH_SPEEDUP, paper: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run the experiment (or one ablation) and write results.json, tables.md and the plots to ``out``."""
    from mmpa_bt.app.runner import write_json_atomic
    from mmpa_bt.bench.paper_report import (
        load_paper,
        plot_error_vs_iteration,
        plot_parking_vs_ipe,
        plot_tip_positions,
        write_tables,
    )

    paper = load_paper() if paper is None else paper
    advance = advance or (lambda _msg: None)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.time()
    results: dict[str, Any] = {"seed": int(seed), "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
                               "settings": {"trials": trials, "ablation": ablation, "sites": sites,
                                            "speedup": speedup, "baselines": list(BASELINES),
                                            "single_shot_alpha": SINGLE_SHOT_ALPHA},
                               "notes": [], "noise_model": {}}
    per_site_trials: dict[str, list[dict]] = {}

    if ablation is None:
        n = trials or DEFAULT_TRIALS
        if set_total:
            set_total(n * len(sites))
        results["sites"] = {}
        results["trials"] = {}
        for site in sites:
            world = world_for_site(site, speedup)
            if world.note:
                results["notes"].append(f"{site}: {world.note}")
            variant = IPEVariant(ALPHA[0], ALPHA[1], BETA[site])
            with SiteBench(site, world.path, world.overrides, seed=seed,
                           registration_config=registration_config_for(world.use_color, seed)) as bench:
                (recs,) = _run_trials(bench, [variant], n, baselines=True, advance=advance, label=site)
                results["noise_model"][site] = _noise_model(bench, world)
                results["sites"][site] = _site_block(bench, world, variant, recs)
            results["trials"][site] = recs
            per_site_trials[site] = recs
    elif ablation in ("alpha", "beta"):
        n = trials or DEFAULT_TRIALS
        if set_total:
            set_total(n * 5 * len(sites))
        abl: dict[str, Any] = {"kind": ablation, "sites": {}}
        results["ablation"] = abl
        results["trials"] = {}
        for site in sites:
            world = world_for_site(site, speedup)
            if world.note:
                results["notes"].append(f"{site}: {world.note}")
            if ablation == "alpha":
                at = _get_list(paper, ["ablation_alpha", "alpha_translation_m"], _ALPHAS[0])
                ar = _get_list(paper, ["ablation_alpha", "alpha_rotation_deg"], _ALPHAS[1])
                variants = [IPEVariant(t, r, BETA[site]) for t, r in zip(at, ar)]
                values = [f"{t * 1000:g} mm / {r:g} deg" for t, r in zip(at, ar)]
                labels = [f"alpha_{i + 1}" for i in range(len(variants))]
            else:
                betas = _get_list(paper, ["ablation_beta", "beta", site], _BETAS[site])
                variants = [IPEVariant(ALPHA[0], ALPHA[1], int(b)) for b in betas]
                values = [str(int(b)) for b in betas]
                labels = [f"beta_{i + 1}" for i in range(len(variants))]
            with SiteBench(site, world.path, world.overrides, seed=seed,
                           registration_config=registration_config_for(world.use_color, seed)) as bench:
                groups = _run_trials(bench, variants, n, baselines=False, advance=advance, label=site)
                results["noise_model"][site] = _noise_model(bench, world)
                figs = [_site_block(bench, world, v, g) for v, g in zip(variants, groups)]
            abl["sites"][site] = {"labels": labels, "values": values, "variants": figs, "scene": world.scene}
            results["trials"][site] = {lab: g for lab, g in zip(labels, groups)}
    elif ablation == "scenes":
        n = trials or DEFAULT_SCENE_TRIALS
        site = "site1"        # Table A.7: the scenes on a flat floor with Site 1's parking spread
        choices = {s: world_for_scene(s, speedup) for s in SCENES}
        if set_total:
            set_total(n * sum(1 for c in choices.values() if c.available))
        abl = {"kind": "scenes", "site": site, "trials_per_scene": n, "scenes": {}}
        results["ablation"] = abl
        results["trials"] = {}
        variant = IPEVariant(ALPHA[0], ALPHA[1], 5)     # Appendix A: beta = 5 for the scenes
        for scene, world in choices.items():
            if not world.available:
                abl["scenes"][scene] = {"available": False, "reason": world.note}
                results["notes"].append(f"scene {scene}: NOT RUN: {world.note}")
                continue
            with SiteBench(f"{site}/{scene}", world.path, world.overrides, seed=seed,
                           registration_config=registration_config_for(world.use_color, seed)) as bench:
                (recs,) = _run_trials(bench, [variant], n, baselines=False, advance=advance, label=scene)
                results["noise_model"][scene] = _noise_model(bench, world)
                fig = _site_block(bench, world, variant, recs)
            fig["available"] = True
            fig["colored_registration"] = world.use_color
            abl["scenes"][scene] = fig
            results["trials"][scene] = recs
    else:
        raise BenchArgumentError(f"--ablation: unknown {ablation!r}; choose one of {', '.join(ABLATIONS)}")

    results["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S")
    results["seconds"] = time.time() - t_start
    write_json_atomic(out / "results.json", results)
    write_tables(results, paper, out / "tables.md")
    plots = []
    if per_site_trials:
        plots += [plot_error_vs_iteration(per_site_trials, out / "error_vs_iteration.png"),
                  plot_parking_vs_ipe(per_site_trials, out / "parking_vs_ipe_error.png"),
                  plot_tip_positions(per_site_trials, out / "tip_positions.png")]
    if results.get("ablation"):
        from mmpa_bt.bench.paper_report import plot_ablation

        plots.append(plot_ablation(results, paper, out / f"ablation_{ablation}.png"))
    results["_plots"] = [str(p) for p in plots]
    return results


def _get_list(d: dict[str, Any], keys: list[str], default: list) -> list:
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return list(default)
        d = d[k]
    return list(d) if isinstance(d, list) else list(default)


# ----------------------------------------------------------------------------- CLI

def parse_sites(site: str) -> list[str]:
    if site == "all":
        return list(SITES)
    if site not in SITES:
        raise BenchArgumentError(f"--site: unknown {site!r}; choose one of {', '.join(SITES)} or all")
    return [site]


def summary_table(results: dict[str, Any], paper: dict[str, Any]):
    """A rich Table: our figures beside the paper's, per site or per ablation variant."""
    from rich.table import Table

    from mmpa_bt.bench.paper_report import SITE_TITLES, _get, fmt

    if results.get("sites"):
        sites = list(results["sites"])
        t = Table(title=f"mmpa bench paper, seed {results.get('seed')}: ours | paper (Tables 'The error of IPE's "
                        "estimation', 'Initial Parking Pose Accuracy', Section 'Executed Path's Accuracy')")
        t.add_column("figure")
        for s in sites:
            t.add_column(f"{SITE_TITLES[s]} ours", justify="right")
            t.add_column("paper", justify="right", style="dim")
        rows = [("suc", "suc", ("ipe_error", "suc"), 4, 1), ("L_mean", "L_mean", ("ipe_error", "L_mean"), 2, 1),
                ("E_R mean", "E_R_mean", ("ipe_error", "E_R_mean"), 4, 1),
                ("E_t mean (mm)", "E_t_mean", ("ipe_error", "E_t_mean_m"), 2, 1000),
                ("parking E_t mean (mm)", ("parking", "E_t_mean"), ("initial_parking_pose", "E_t_mean_m"), 1, 1000),
                ("path error mean (mm)", ("path_error_mm", "mean"), ("executed_path_needle_mm", "mean"), 3, 1),
                ("path error max (mm)", ("path_error_mm", "max"), ("executed_path_needle_mm", "max"), 3, 1),
                ("single_shot path mean (mm)", ("baselines", "single_shot", "path_error_mm", "mean"), None, 3, 1),
                ("planar path mean (mm)", ("baselines", "planar", "path_error_mm", "mean"), None, 3, 1),
                ("replay path mean (mm)", ("baselines", "replay", "path_error_mm", "mean"), None, 2, 1),
                ("registration median (s)", "register_s_median", None, 2, 1)]
        for label, key, pkey, digits, scale in rows:
            cells = [label]
            for s in sites:
                keys = key if isinstance(key, tuple) else (key,)
                v = _get(results["sites"][s], *keys)
                pv = _get(paper, *pkey, s) if pkey else None
                cells += [fmt(None if v is None else v * scale, digits),
                          "-" if pkey is None else fmt(None if pv is None else pv * scale, digits)]
            t.add_row(*cells)
        cells = ["suc 95 % (Wilson)"]
        for s in sites:
            ci = results["sites"][s].get("suc_wilson95")
            cells += ["-" if ci is None else f"{ci[0]:.3f}-{ci[1]:.3f}", "-"]
        t.add_row(*cells)
        return t
    abl = results["ablation"]
    t = Table(title=f"mmpa bench paper --ablation {abl['kind']}, seed {results.get('seed')}: ours | paper (Appendix A)")
    t.add_column("variant")
    for c in ("suc", "L_mean", "E_R mean", "E_t mean (mm)", "path max (mm)"):
        t.add_column(f"{c} ours", justify="right")
        t.add_column("paper", justify="right", style="dim")
    if abl["kind"] == "scenes":
        items = [(f"Ex {n}", f, ("ablation_scenes",), n) for n, f in abl["scenes"].items()]
    else:
        items = [(f"{SITE_TITLES[s]} {lab} ({val})", f, (f"ablation_{abl['kind']}", s), j)
                 for s, b in abl["sites"].items() for j, (lab, val, f) in
                 enumerate(zip(b["labels"], b["values"], b["variants"]))]
    for name, f, pbase, idx in items:
        if not f.get("available", True):
            t.add_row(name, "[red]not available[/red]", *["-"] * 9)
            continue

        def pv(k: str, scale: float = 1.0, digits: int = 4, pbase=pbase, idx=idx) -> str:
            v = _get(paper, *pbase, k, idx)
            return fmt(None if v is None else v * scale, digits)

        t.add_row(name, fmt(f.get("suc")), pv("suc"), fmt(f.get("L_mean"), 2), pv("L_mean", digits=2),
                  fmt(f.get("E_R_mean")), pv("E_R_mean"),
                  fmt(None if f.get("E_t_mean") is None else f["E_t_mean"] * 1000, 2), pv("E_t_mean_m", 1000, 2),
                  fmt(_get(f, "path_error_mm", "max"), 3), "-")
    return t


def run_cli(site: str, trials: int | None, seed: int, ablation: str | None, out: Path) -> int:
    """``mmpa bench paper``: 0 done, 1 something requested could not run (e.g. a missing scene), 2 bad arguments."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from drivers.interfaces import DriverError
    from mmpa_bt.app.connection import RobotConnectionError
    from mmpa_bt.app.teach import TeachError
    from mmpa_bt.bench.paper_report import load_paper

    console = Console(highlight=False)
    try:
        sites = parse_sites(site)
        if ablation is not None and ablation not in ABLATIONS:
            raise BenchArgumentError(f"--ablation: unknown {ablation!r}; choose one of {', '.join(ABLATIONS)}")
        if trials is not None and trials < 1:
            raise BenchArgumentError("--trials: must be at least 1")
    except BenchArgumentError as exc:
        console.print(f"[red]error[/red]: {exc}")
        return 2
    paper = load_paper()
    if not paper:
        console.print("[yellow]the paper's figures (shared/paper/results.json) were not found: shown as '-'[/yellow]")
    progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                        TimeElapsedColumn(), TimeRemainingColumn(), TextColumn("{task.fields[last]}"),
                        console=console, transient=False)
    with progress:
        task = progress.add_task("bench paper", total=None, last="teaching")

        def set_total(n: int) -> None:
            progress.update(task, total=n)

        done = {"n": 0}

        def advance(msg: str) -> None:
            progress.update(task, advance=1, last=msg)
            done["n"] += 1
            if not console.is_terminal:   # a log, not a terminal: one line per step instead of a bar
                total = progress.tasks[0].total
                console.print(f"[{done['n']}/{int(total) if total else '?'}] {msg}")

        try:
            results = run_paper(sites, trials, seed, ablation, out, advance=advance, set_total=set_total, paper=paper)
        except KeyboardInterrupt:
            console.print("[red]interrupted[/red]: no results written")
            return 130
        except (DriverError, TeachError, RobotConnectionError, ValueError) as exc:
            # the simulated robot could not be set up or taught: nothing to measure
            console.print(f"[red]error[/red]: the bench could not run: {type(exc).__name__}: {exc}")
            return 1
    for note in results.get("notes", []):
        console.print(f"[yellow]note[/yellow]: {note}")
    console.print(summary_table(results, paper))
    console.print(f"wrote {Path(out) / 'results.json'}, {Path(out) / 'tables.md'}"
                  + "".join(f", {Path(p).name}" for p in results.get("_plots", [])))
    missing = [n for n, f in (results.get("ablation", {}).get("scenes", {}) or {}).items() if not f.get("available", True)]
    if missing:
        console.print(f"[red]not run[/red]: scene(s) {', '.join(missing)} not available in the simulator")
        return 1
    return 0


__all__ = [
    "ALPHA",
    "BETA",
    "SCENES",
    "SITES",
    "BenchArgumentError",
    "registration_config_for",
    "run_cli",
    "run_paper",
    "trial_entropy",
    "world_for_scene",
    "world_for_site",
]

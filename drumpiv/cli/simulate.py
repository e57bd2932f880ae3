"""`drumpiv simulate`: the built-in 2D DEM drum."""

from __future__ import annotations

import warnings
from pathlib import Path

import typer
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from drumpiv.api._warn import DrumpivWarning
from drumpiv.cli._app import app, console
from drumpiv.errors import InputError, UsageError
from drumpiv.units import rpm_to_rad_s


def _floats(text: str, what: str) -> list[float]:
    try:
        vals = [float(v) for v in str(text).split(",") if v.strip() != ""]
    except ValueError as exc:
        raise UsageError(f"{what} must be a number or a comma-separated list, got {text!r}") \
            from exc
    if not vals:
        raise UsageError(f"{what} is empty")
    return vals


def _duration(seconds: float) -> str:
    """``1 h 02 min``, ``6 min 12 s``, ``41 s``: a wall time for a log line."""
    s = int(round(max(seconds, 0.0)))
    if s >= 3600:
        return f"{s // 3600} h {s % 3600 // 60:02d} min"
    if s >= 60:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s} s"


def _grains(n: int) -> str:
    return f"{n:,}".replace(",", " ")


class LogProgress:
    """Progress as plain lines, for a log (stdout not a terminal, where a bar shows nothing).

    A line at most every ``every_s`` seconds of wall time, and when the phase changes::

        fill 35 % (4 120 of 11 800 grains placed, falling), 1 min 12 s
        rotation 1.25 of 3 rev, 1.9e7 particle-steps/s, ETA 6 min 10 s

    Same interface as the bar (a context manager with ``add_task`` and ``update``), so the
    command drives either.
    """

    def __init__(self, print_line, every_s: float = 30.0, clock=None):
        import time

        self._print = print_line
        self.every_s = float(every_s)
        self._clock = clock or time.monotonic
        self._last = -float("inf")
        self._phase = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def add_task(self, *args, **kwargs):
        return 0

    def update(self, task, *, phase: str, info: dict | None = None, **fields) -> None:
        info = info or {}
        now = self._clock()
        done = info.get("fraction", 0.0) >= 1.0 and phase == "rotating"
        if phase == self._phase and now - self._last < self.every_s and not done:
            return
        self._phase, self._last = phase, now
        self._print(self.line(phase, info))

    @staticmethod
    def line(phase: str, info: dict) -> str:
        """The text of one progress line."""
        wall = _duration(info.get("wall_s", 0.0))
        if phase == "filling":
            stage = {"place": "placing", "fall": "falling", "settle": "settling",
                     "trim": "trimming to the fill level", "resettle": "settling again",
                     "done": "settled"}.get(info.get("stage"), info.get("stage", ""))
            pct = 100.0 * info.get("fraction", 0.0)
            n_tot = info.get("n_total")
            grains = (f"{_grains(info.get('n_placed', 0))} of {_grains(n_tot)} grains placed, "
                      if n_tot else "")
            return (f"fill {pct:.0f} % ({grains}{stage}; t = "
                    f"{info.get('fill_time_s', 0.0):.2f} s simulated), {wall}")
        rev, tot = info.get("revolutions", 0.0) or 0.0, info.get("revolutions_total")
        if tot is not None and tot == tot and tot != float("inf"):
            where = f"rotation {rev:.2f} of {tot:.3g} rev"
        else:
            where = (f"rotation t = {info.get('time_s', 0.0):.3g} of "
                     f"{info.get('duration_s', float('nan')):.3g} s")
        rate = info.get("particle_steps_per_s")
        rate_txt = f", {rate:.2g} particle-steps/s" if rate else ""
        eta = info.get("eta_s")
        eta_txt = f", ETA {_duration(eta)}" if eta is not None else ""
        return f"{where}{rate_txt}{eta_txt}, {wall}"


def _progress_bar():
    return Progress(
        TextColumn("[bold]{task.fields[phase]}"),
        BarColumn(),
        TextColumn("t = {task.fields[t]:.2f} s  rev = {task.fields[rev]:.2f}"),
        TimeElapsedColumn(),
        console=console,
        transient=False,
    )


@app.command()
def simulate(
    eta: str = typer.Option(..., "--eta", help="Concavity eta in [0, 1) (comma list for a sweep)."),
    omega_rpm: str = typer.Option(..., "--omega-rpm", help="Drum speed, rpm (>= 0; comma list)."),
    out: Path = typer.Option(..., "--out", help="Output folder."),
    drum_radius_grains: float = typer.Option(
        40.0, "--drum-radius-grains", help="Drum radius in mean grain radii (the paper: 150)."),
    revolutions: float = typer.Option(1.0, "--revolutions", help="Drum turns after filling."),
    seed: int = typer.Option(0, "--seed", help="Random seed (grain sizes, places, orientations)."),
    fill: float = typer.Option(0.5, "--fill", help="Filled fraction of the drum area."),
    rotation: str = typer.Option("cw", "--rotation", help="cw or ccw, as the camera sees it."),
    save_fps: float = typer.Option(60.0, "--save-fps", help="States saved per simulated second."),
    grain_radius_m: float = typer.Option(2e-3, "--grain-radius-m", help="Mean radius r̄ (m)."),
    restitution: float = typer.Option(0.3, "--restitution", help="Normal restitution e."),
    steps_per_period: float = typer.Option(
        50.0, "--steps-per-period", help="Time steps per stiffest contact period."),
    dt_s: float = typer.Option(None, "--dt-s", help="Force the time step (s); checked."),
    duration_s: float = typer.Option(
        None, "--duration-s", help="Simulated seconds of rotation (instead of revolutions)."),
    checkpoint_every_s: float = typer.Option(
        60.0, "--checkpoint-every-s", help="Wall-clock seconds between checkpoints."),
    resume: bool = typer.Option(False, "--resume", help="Continue from checkpoint.npz."),
    shape_sweep: bool = typer.Option(
        False, "--shape-sweep", help="Run every (eta, omega) pair; one sub-folder each."),
    no_analysis: bool = typer.Option(False, "--no-analysis", help="Only the states."),
    no_states: bool = typer.Option(
        False, "--no-states", help="No dem.nc: the analysis is made as the run goes and kept "
        "in checkpoint.npz, so a run goes on from its checkpoint alone (no renders)."),
    threads: int = typer.Option(
        None, "--threads", help="Threads of the DEM kernels per run (default: the cores). A "
        "run is bit-for-bit reproducible for a given count; --resume keeps the checkpoint's."),
    fill_method: str = typer.Option(
        "rain", "--fill-method", help="rain (batches from a loose lattice) or layers (every "
        "grain placed at once in layers from the bottom, a short fall: faster for crosses)."),
    progress_every_s: float = typer.Option(
        30.0, "--progress-every-s", help="Off a terminal: wall seconds between progress lines."),
    scheduler: str = typer.Option(
        None, "--scheduler", help="dask.distributed scheduler ADDRESS: the --shape-sweep runs "
        "go to its workers (shared disk), each resuming from its checkpoint."),
) -> None:
    """Run the 2D DEM rotating drum (disks to concave crosses): dem.nc, checkpoint.npz,
    states.csv, summary.json, profiles.csv."""
    from drumpiv.api._folders import simulate as run_one
    from drumpiv.campaign.executors import make_executor
    from drumpiv.campaign.simulate import simulate_sweep
    from drumpiv.dem.solver import DemConfig, validate_config

    etas = _floats(eta, "--eta")
    rpms = _floats(omega_rpm, "--omega-rpm")
    if (len(etas) > 1 or len(rpms) > 1) and not shape_sweep:
        raise UsageError("several values of --eta or --omega-rpm need --shape-sweep")
    if scheduler is not None and not shape_sweep:
        raise UsageError("--scheduler sends the runs of a --shape-sweep; add --shape-sweep")
    if no_states and no_analysis:
        raise UsageError("--no-states with --no-analysis would keep nothing but the checkpoint")
    if threads is not None and threads < 1:
        raise InputError(f"--threads must be >= 1, got {threads}")
    if save_fps <= 0:
        raise UsageError(f"--save-fps must be > 0, got {save_fps}")
    cfgs = [
        DemConfig(eta=e, omega_rad_s=rpm_to_rad_s(w), rotation=rotation,
                  drum_radius_grains=drum_radius_grains, r_mean_m=grain_radius_m, fill=fill,
                  revolutions=revolutions, duration_s=duration_s, restitution=restitution,
                  steps_per_period=steps_per_period, dt_s=dt_s, save_every_s=1.0 / save_fps,
                  seed=seed, fill_method=fill_method)
        for e in etas for w in rpms
    ]
    for c in cfgs:  # refuse impossible parameters before anything runs: a usage error (exit 2)
        try:
            validate_config(c)
        except InputError as exc:
            raise UsageError(str(exc)) from None

    if scheduler is not None:
        def done(folder, summary, error):
            if error is not None:
                console.print(f"[red]{folder}: failed: {error}")
            else:
                console.print(f"{folder}: {summary['n_grains']} grains, theta = "
                              f"{summary['theta_deg']:.2f} deg"
                              + (" (resumed)" if summary.get("resumed") else ""))

        with make_executor(scheduler=scheduler) as ex:
            console.print(f"{len(cfgs)} runs to {scheduler} ({ex.n_workers} worker threads)")
            table = simulate_sweep(cfgs, out, checkpoint_every_s=checkpoint_every_s,
                                   resume=True, analyze=not no_analysis, executor=ex,
                                   threads=threads, on_done=done, save_states=not no_states)
        console.print(f"{len(table)} runs; summaries in {out / 'sweep.csv'}")
        return

    # a bar on a terminal; off one (a log, a pipe) the bar shows nothing until the end, so
    # plain lines every --progress-every-s instead
    on_terminal = console.is_terminal
    with (_progress_bar() if on_terminal
          else LogProgress(lambda text: console.print(text, markup=False, highlight=False),
                           every_s=progress_every_s)) as bar:
        task = bar.add_task("dem", total=1.0, phase="filling", t=0.0, rev=0.0)

        def progress(phase, info):
            if on_terminal:
                bar.update(task, completed=info.get("fraction", 0.0), phase=phase,
                           t=info.get("time_s", 0.0), rev=info.get("revolutions", 0.0) or 0.0)
            else:
                bar.update(task, phase=phase, info=info)

        if shape_sweep:
            table = simulate_sweep(cfgs, out, progress=progress,
                                   checkpoint_every_s=checkpoint_every_s, resume=resume,
                                   analyze=not no_analysis, threads=threads,
                                   save_states=not no_states)
            console.print(f"{len(table)} runs; summaries in {out / 'sweep.csv'}")
            return
        with warnings.catch_warnings():  # the summary below says how the fit went
            warnings.simplefilter("ignore", DrumpivWarning)
            summary = run_one(eta=etas[0], omega_rpm=rpms[0], out=out, rotation=rotation,
                              drum_radius_grains=drum_radius_grains, revolutions=revolutions,
                              seed=seed, fill=fill, save_fps=save_fps,
                              grain_radius_m=grain_radius_m, restitution=restitution,
                              steps_per_period=steps_per_period, dt_s=dt_s,
                              duration_s=duration_s, checkpoint_every_s=checkpoint_every_s,
                              resume=resume, no_analysis=no_analysis, threads=threads,
                              fill_method=fill_method, no_states=no_states,
                              progress=progress).summary
    console.print(
        f"{summary['n_grains']} grains, {summary['n_steps']} steps of {summary['dt_s']:.3g} s "
        f"in {summary['wall_s']:.1f} s ({summary['particle_steps_per_s']:.3g} particle-steps/s); "
        f"theta = {summary['theta_deg']:.2f} deg. Results in {out}")

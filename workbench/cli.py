"""The `maple-workbench` command line: Rerun recordings (record, open) and the viser app (serve).

Only this module prints (the library modules log).
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path
from typing import Annotated

import typer

from maple.errors import MapleError, MapleInputError

app = typer.Typer(
    name="maple-workbench",
    help="Debugging workbench for MAPLE latent rollouts (Rerun recordings, viser web app).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)

SETUP_HELP = ("A planner setup, repeatable: comma-separated tokens 'default', 'selector', "
              "'planner=K', 'scorer', 'sample', 'log' (the same setups as the web app's; an "
              "unknown token is answered with what each one means).")


@app.command("versions")
def versions() -> None:
    """Print the versions of the viewer libraries the workbench is built on."""
    import rerun
    import viser

    import maple

    typer.echo(f"maple {maple.__version__}, rerun-sdk {rerun.__version__}, viser "
               f"{viser.__version__}")


def _load_scene(spec: str):
    """A scene file, or TYPE@SEED to generate one."""
    from maple.scene.generator import generate_scene, list_scenario_types
    from maple.scene.io import load_scene

    if "@" in spec and not Path(spec).exists():
        name, _, seed = spec.partition("@")
        if name not in list_scenario_types():
            raise MapleInputError(f"unknown scenario type {name!r} (see `maple scenes types`)",
                                  field="--scene")
        try:
            return generate_scene(name, int(seed))
        except ValueError as e:
            raise MapleInputError(f"seed must be an integer, got {seed!r}",
                                  field="--scene") from e
    return load_scene(spec)


@app.command("record")
def record(
    scene: Annotated[str, typer.Option(help="A scene file (.json / .json.gz) or TYPE@SEED.")],
    out: Annotated[Path, typer.Option("-o", "--out", help="The .rrd file to write.")],
    checkpoint: Annotated[Path | None, typer.Option(
        help="A model checkpoint (model.json of a run); none: an untrained model.")] = None,
    planner: Annotated[list[str] | None, typer.Option(help=SETUP_HELP)] = None,
    t: Annotated[int | None, typer.Option(help="Window start step (default: the first).")] = None,
    seed: Annotated[int, typer.Option(help="Seed of sampled setups.")] = 0,
    trust_config: Annotated[bool, typer.Option(
        "--trust-config", help="Build a checkpoint's model even when its config asks for more "
        "than the limits (over 200M parameters, pretrained weights from a folder): only for a "
        "checkpoint you trust.")] = False,
) -> None:
    """Record the latent rollouts of one scene, one per planner setup, side by side in one
    Rerun recording (to share a case with a colleague)."""
    import torch

    from maple.data.dataset import collate
    from maple.data.samples import make_sample, valid_windows
    from maple.rollout import rollout
    from workbench.rerun.rollout_logger import recording_file

    if out.suffix != ".rrd":
        raise MapleInputError("the output must be a .rrd file", source=out)
    if out.is_dir():
        raise MapleInputError("is a folder, not a .rrd file", source=out)
    if checkpoint is None:
        from maple.data.config import SampleConfig
        from maple.model import MapleModel, ModelConfig

        torch.manual_seed(0)
        model, data = MapleModel(ModelConfig(), SampleConfig()).eval(), SampleConfig()
        typer.echo("no --checkpoint: recording an untrained model (random weights)", err=True)
    else:
        from maple.train.trainer import load_model

        model, cfg = load_model(checkpoint, trust_config=trust_config)
        data = cfg.sample
    from workbench.session import parse_setup, rollout_kwargs

    setups = planner or ["default", "selector"]
    parsed = [rollout_kwargs(parse_setup(text, "model", model.num_planners), model.num_planners)
              for text in setups]  # before any file
    sc = _load_scene(scene)
    wins = valid_windows(sc, data)
    if not wins:
        raise MapleInputError("no window of this scene fits the model's sample config",
                              source=scene)
    start = wins[0] if t is None else t
    if start not in wins:
        raise MapleInputError(f"t={start} is not a valid window start (valid: {wins[0]}.."
                              f"{wins[-1]})", field="--t")
    batch = collate([make_sample(sc, start, data)])
    gen = torch.Generator().manual_seed(seed)
    with recording_file(out, "--out") as log:  # a temporary file, renamed when complete
        log.log_map(sc)
        for i, (text, kw) in enumerate(zip(setups, parsed, strict=True)):
            kw = dict(kw)
            k = kw.pop("planner")
            po = None if k is None else torch.full((1, batch.num_reactive), k)
            with torch.no_grad():
                tr = rollout(model, batch, planner_override=po, generator=gen, **kw)
            name = "".join(c if c.isalnum() else "_" for c in text) or f"setup{i}"
            log.log_trace(tr.detach(), train_step=i, prefix=name)
            r = tr.rewards
            typer.echo(f"{text}: return {float(r.total[0]):.2f}, collisions "
                       f"{int(tr.collision[0, :, 1:].any(-1).sum())}, min TTC "
                       f"{float(tr.ttc[0, :, 1:].min()):.2f} s")
    typer.echo(f"wrote {out} ({len(setups)} setups of {sc.meta.scene_id} at t={start})")


@app.command("sweep")
def sweep(
    scene: Annotated[str, typer.Option(help="A scene file (.json / .json.gz) or TYPE@SEED.")],
    agent: Annotated[str, typer.Option(help="The id of the agent whose parameter varies.")],
    param: Annotated[str, typer.Option(
        help="speed (m/s), lon (m along its path), lat (m to its left), heading (deg), delay "
             "(s), planner (pool ids) or behavior (categories).")],
    out: Annotated[Path, typer.Option("-o", "--out", help="The CSV file to write.")],
    range_: Annotated[str | None, typer.Option(
        "--range", help="LO:HI, both ends included (planner: ids, e.g. 1:4).")] = None,
    n: Annotated[int, typer.Option(help="Points of the range (at most 64).")] = 16,
    values: Annotated[str | None, typer.Option(
        help="Comma-separated values instead of --range (behavior: names, e.g. "
             "NORMAL,AGGRESSIVE).")] = None,
    checkpoint: Annotated[Path | None, typer.Option(
        help="A model checkpoint (model.json of a run); none: an untrained model.")] = None,
    t: Annotated[int | None, typer.Option(help="Window start step (default: the first).")] = None,
    threshold: Annotated[float, typer.Option(
        help="Minimum TTC (s) under which a variant is critical (a collision always is).")
    ] = 1.0,
    rrd: Annotated[Path | None, typer.Option(
        help="Also write the variants' rollouts as a Rerun recording (one trace each).")
    ] = None,
    trust_config: Annotated[bool, typer.Option(
        "--trust-config", help="Build a checkpoint's model even when its config asks for more "
        "than the limits: only for a checkpoint you trust.")] = False,
) -> None:
    """Sweep one agent's parameter over a range: every variant of the scene in one batched
    latent rollout; per variant the ego's collision, minimum TTC, progress and total reward;
    the critical value (the first variant where the ego collides or its TTC drops under
    --threshold)."""
    from maple.fileio import atomic_write_text
    from workbench.sweep import SweepSpec, run_sweep, sweep_recording

    for path, suffix, flag in ((out, ".csv", "--out"), (rrd, ".rrd", "--rrd")):
        if path is not None and (path.suffix != suffix or path.is_dir()):
            raise MapleInputError(f"must be a {suffix} file", source=path, field=flag)
    if (range_ is None) == (values is None):
        raise MapleInputError("give --range LO:HI or --values, not both or neither",
                              field="--range")
    if range_ is not None:
        lo, sep, hi = range_.partition(":")
        if not sep:
            raise MapleInputError(f"--range is LO:HI, got {range_!r}", field="--range")
        spec = SweepSpec.make(agent, param, lo.strip(), hi.strip(), n)
    else:
        spec = SweepSpec.make(agent, param, values=[v.strip() for v in values.split(",")
                                                    if v.strip()])
    model, data = _model(checkpoint, trust_config)
    sc = _load_scene(scene)
    result = run_sweep(model, data, sc, spec, t, threshold=threshold)
    text = result.csv_text()
    if rrd is not None:
        sweep_recording(result, sc, rrd)
    atomic_write_text(out, text)
    for row in result.rows():
        typer.echo(f"{spec.param} = {row[spec.param]:>10}: collision "
                   f"{'yes' if row['ego_collision'] else 'no ':3}  min TTC "
                   f"{row['min_ttc_s']:.2f} s  progress {row['ego_progress_m']:.1f} m  reward "
                   f"{row['total_reward']:.2f}" + ("  <- critical" if row["critical"] else ""))
    crit = result.critical_value
    typer.echo(("critical value: none (no collision, TTC >= "
                f"{threshold:g} s)") if crit is None else
               f"critical value: {spec.param} = {spec.label(crit)} {spec.unit}")
    typer.echo(f"{len(result.values)} variants in one batched rollout: "
               f"{result.rollout_s:.2f} s; wrote {out}" + (f" and {rrd}" if rrd else ""))


def _model(checkpoint: Path | None, trust_config: bool):
    """The checkpoint's model and sample config, or an untrained model (said on stderr)."""
    import torch

    if checkpoint is None:
        from maple.data.config import SampleConfig
        from maple.model import MapleModel, ModelConfig

        torch.manual_seed(0)
        typer.echo("no --checkpoint: an untrained model (random weights)", err=True)
        return MapleModel(ModelConfig(), SampleConfig()).eval(), SampleConfig()
    from maple.train.trainer import load_model

    model, cfg = load_model(checkpoint, trust_config=trust_config)
    return model.eval(), cfg.sample


def _has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


@app.command("open")
def open_(
    path: Annotated[Path, typer.Argument(help="A .rrd recording.")],
    web: Annotated[bool | None, typer.Option(
        "--web/--native", help="Web viewer (default where there is no display) or native.")] = None,
    host: Annotated[str, typer.Option(help="Address the web viewer binds to.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="Web viewer HTTP port.")] = 9090,
) -> None:
    """Open a recording in the Rerun viewer bundled with rerun-sdk; without a display, serve
    the web viewer on 127.0.0.1 and print its address."""
    from workbench.recordings import check_complete, list_entities
    from workbench.web_server import check_bind

    list_entities(path)  # a clear error for a missing or corrupted file
    check_complete(path)  # the viewer would show a cut file without a word
    if not 1 <= port <= 65534:
        raise MapleInputError(f"port must be 1..65534 (the next one serves the data), got "
                              f"{port}", field="--port")
    use_web = (not _has_display()) if web is None else web
    if use_web:
        check_bind(host)
    exe = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    if exe is None:
        raise MapleInputError("the rerun viewer binary is not installed (pip install rerun-sdk)")
    if not use_web:
        os.execv(exe, [exe, str(path)])
    if host not in ("127.0.0.1", "localhost", "::1"):
        typer.echo(f"warning: serving on {host}: reachable from other machines", err=True)
    grpc = port + 1
    cmd = [exe, "--serve-web", "--bind", host, "--web-viewer-port", str(port), "--port",
           str(grpc), str(path)]
    typer.echo(f"serving {path} at http://{host}:{port}/?url=rerun%2Bhttp%3A%2F%2F{host}%3A"
               f"{grpc}%2Fproxy (Ctrl-C stops)", err=False)
    sys.stdout.flush()
    os.execv(exe, cmd)  # the viewer replaces this process: stopping it stops the server


@app.command("serve")
def serve(
    checkpoint: Annotated[list[Path] | None, typer.Option(
        help="A trained model checkpoint (model.json of a run, or the run folder); repeat to "
             "compare checkpoints. None: an untrained model (the page says so).")] = None,
    scenes: Annotated[Path, typer.Option(
        help="Scene browser folder (generated or imported scenes; edited scenes are saved "
             "here).")] = Path("out/scenes"),
    recording: Annotated[Path | None, typer.Option(
        help="A .rrd recording to offer for replay first.")] = None,
    eval_: Annotated[Path | None, typer.Option(
        "--eval", help="A maple eval output folder for the Failures tab (its routes by "
        "driving score with their infractions).")] = None,
    recordings: Annotated[Path, typer.Option(
        help="Recordings folder (the picker's choices; comparisons are exported here).")
    ] = Path("out/recordings"),
    scene: Annotated[str | None, typer.Option(
        help="The first scene: a file or TYPE@SEED (default: the first file in --scenes, "
             "else a generated one).")] = None,
    host: Annotated[str, typer.Option(help="Address to bind (127.0.0.1: this machine only).")
                    ] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="HTTP port.")] = 8080,
    threads: Annotated[int, typer.Option(
        help="torch CPU threads for the rollouts (default 1: a rollout is many small ops, and "
             "on a small machine shared with a browser one thread was fastest; 0: torch's "
             "default).")] = 1,
    allow_origin: Annotated[list[str] | None, typer.Option(
        help="Also accept the websocket of pages from this origin (scheme://host[:port]), "
             "repeatable. By default only the served address and its loopback aliases are "
             "accepted, so that another web page open in the browser cannot drive the "
             "workbench.")] = None,
    allow_any_origin: Annotated[bool, typer.Option(
        help="Accept the websocket of any web page (unsafe: any site open in the browser can "
             "run the model and write scenes).")] = False,
    trust_config: Annotated[bool, typer.Option(
        "--trust-config", help="Build a checkpoint's model even when its config asks for more "
        "than the limits (over 200M parameters, pretrained weights from a folder): only for a "
        "checkpoint you trust.")] = False,
) -> None:
    """Serve the workbench web app: edit a scene's agents, rerun the latent rollout and compare
    planner setups side by side; Ctrl-C stops."""
    import time

    from workbench.web_server import check_bind, normalize_origin

    # the arguments first, before the slow imports: a mistake is one line, at once
    if not 1 <= port <= 65535:
        raise MapleInputError(f"port must be 1..65535, got {port}", field="--port")
    if threads < 0:
        raise MapleInputError(f"threads must be >= 0 (0: torch's default), got {threads}",
                              field="--threads")
    for name, folder in (("--scenes", scenes), ("--recordings", recordings)):
        if folder.exists() and not folder.is_dir():
            raise MapleInputError("is a file, not a folder", source=folder, field=name)
    for o in allow_origin or []:
        normalize_origin(o)
    check_bind(host)  # viser would hang on an address it cannot bind

    import torch

    from workbench.app import WorkbenchApp, is_loopback
    from workbench.recordings import list_entities
    from workbench.session import default_model, load_checkpoint

    if threads > 0:
        torch.set_num_threads(threads)
    if recording is not None:
        list_entities(recording)  # a clear error for a missing or corrupted file
    models = {}
    for path in checkpoint or []:
        lm = load_checkpoint(path, trust_config=trust_config)
        name, n = lm.name, 2
        while name in models:
            name, n = f"{lm.name}-{n}", n + 1
        lm.name = name
        models[name] = lm
    if not models:
        lm = default_model()
        models[lm.name] = lm
        typer.echo("no --checkpoint: serving an untrained model (random weights)", err=True)
    first = _load_scene(scene) if scene else None
    if not is_loopback(host):
        typer.echo(f"warning: binding {host}: the workbench is reachable from other machines",
                   err=True)
    if allow_any_origin:
        typer.echo("warning: --allow-any-origin: any web page open in the browser can drive "
                   "the workbench", err=True)
    try:
        if eval_ is not None:
            from workbench.failure_browser import EvalFolder

            EvalFolder.read(eval_)  # a clear error now, not in the page
        wb = WorkbenchApp(models, scenes_dir=scenes, recordings_dir=recordings,
                          recording=recording, scene=first, host=host, port=port,
                          eval_dir=eval_,
                          allow_origins=allow_origin or (), allow_any_origin=allow_any_origin)
    except OSError as err:
        raise MapleInputError(f"cannot serve on {host}:{port}: {err.strerror or err}",
                              field="--port") from None
    if wb.port != port:
        typer.echo(f"port {port} is in use: serving on {wb.port}", err=True)
    typer.echo(f"MAPLE workbench at {wb.url}  (models: {', '.join(models)}; scenes: "
               f"{scenes}; Ctrl-C stops)")
    sys.stdout.flush()
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        typer.echo("stopping")
    finally:
        wb.stop()


def main() -> None:
    try:
        app()
    except MapleError as err:
        typer.echo(f"error: {err}", err=True)
        sys.exit(2)


if __name__ == "__main__":
    main()

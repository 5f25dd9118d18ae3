"""The `maple` command line. Only this module (and workbench/cli.py) prints."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Annotated

import typer

from maple.errors import MapleError, MapleInputError
from maple.outpaths import check_output_dir, check_output_file, make_dir, writing_error

app = typer.Typer(
    name="maple",
    help="MAPLE: latent multi-agent rollouts for end-to-end driving.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
scenes_app = typer.Typer(help="Generate, import, inspect and render scenes.",
                         no_args_is_help=True)
app.add_typer(scenes_app, name="scenes")


def _register() -> None:
    from maple.cli_eval import compare_command, eval_command
    from maple.cli_train import train_command

    app.command("train")(train_command)
    eval_app = typer.Typer(invoke_without_command=True, no_args_is_help=False)
    eval_app.callback(invoke_without_command=True)(eval_command)
    eval_app.command("compare")(compare_command)
    app.add_typer(eval_app, name="eval")


def _err(msg: str) -> None:
    typer.echo(f"error: {msg}", err=True)


MaxAgents = Annotated[int | None, typer.Option(
    "--max-agents", min=1, help="Refuse scenes with more agents than this (default 5000, or "
                                "$MAPLE_MAX_AGENTS).")]
MaxDecompressedMb = Annotated[float | None, typer.Option(
    "--max-decompressed-mb", min=0.001, help="Refuse files whose JSON text (after gzip) is "
    "larger than this many MiB (default 64, or $MAPLE_MAX_DECOMPRESSED_MB).")]


def _limits(max_agents: int | None, max_decompressed_mb: float | None) -> None:
    from maple.limits import set_limits

    set_limits(max_agents=max_agents, max_decompressed_mb=max_decompressed_mb)


def _compact(summary: dict) -> dict:
    """The part of a scene summary that :func:`~maple.scene.summary.set_summary` reads (a
    generate of many scenes keeps one of these per scene, not the whole summary)."""
    a = summary["agents"]
    return {"agents": {"total": a["total"], "by_role": a["by_role"],
                       "by_type": {t: {"all": sum(row.values())}
                                   for t, row in a["by_type"].items()}},
            "duration_s": summary["duration_s"], "scenario_type": summary["scenario_type"],
            "ability": summary["ability"], "source": summary["source"],
            "warnings": {"count": summary.get("warnings", {}).get("count", 0)},
            "notes": summary.get("notes", [])}


def _progress(iterable, total: int, desc: str):
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, unit="scene", file=sys.stderr,
                disable=None, dynamic_ncols=True)


def _scene_path(out: Path, scene_id: str, fmt: str) -> Path:
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in scene_id) or "scene"
    return out / f"{safe}.{fmt}"


def _write_set_summary(out: Path, summaries: list[dict], extra: dict | None = None) -> dict:
    from maple.scene.io import atomic_write_bytes
    from maple.scene.summary import set_summary

    agg = set_summary(summaries)
    if extra:
        agg.update(extra)
    atomic_write_bytes(out / "summary.json", json.dumps(agg, indent=2).encode())
    return agg


@scenes_app.command("generate")
def scenes_generate(
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder for the scene files.")],
    types: Annotated[str, typer.Option(
        "--types", help="Comma-separated scenario types, or 'all'. See `maple scenes types`.")
    ] = "all",
    n: Annotated[int, typer.Option("--n", min=1, help="Number of scenes (at most 1,000,000, "
                                                      "or $MAPLE_MAX_SCENES).")] = 16,
    seed: Annotated[int, typer.Option("--seed", help="Base seed; scene i uses a seed derived "
                                                     "from (seed, i).")] = 0,
    fmt: Annotated[str, typer.Option("--format", help="File format: json or json.gz.")
                   ] = "json.gz",
    workers: Annotated[int, typer.Option(
        "--workers", min=0, help="Worker processes (0: one per CPU core, up to 8). Scenes are "
                                 "identical whatever the number.")] = 0,
    duration: Annotated[float, typer.Option(
        "--duration", help="Scene length in seconds (at least 8.5; b2d-lite's scenes are 36 s "
                           "with the route ending where the expert is at 24 s, so --duration "
                           "36 with other seeds builds another held-out suite: `maple eval "
                           "--suite dir:PATH --route-end-s 24`).")] = 15.0,
) -> None:
    """Generate N scenes with the built-in scenario generator and print their summary."""
    from maple.limits import current, how_to_raise
    from maple.scene.generator import generate_scenes, list_scenario_types
    from maple.scene.io import save_scene
    from maple.scene.summary import format_set_summary, scene_summary

    if fmt not in ("json", "json.gz"):
        raise MapleInputError(f"unknown format {fmt!r} (allowed: json, json.gz)", field="--format")
    valid = list_scenario_types()
    chosen = None if types.strip() in ("", "all") else [t.strip() for t in types.split(",")
                                                        if t.strip()]
    if chosen == []:
        raise MapleInputError(f"no scenario type named in {types!r}; valid types: "
                              f"{', '.join(valid)}", field="--types")
    for t in chosen or []:
        if t not in valid:
            raise MapleInputError(f"unknown scenario type {t!r}; valid types: {', '.join(valid)}",
                                  field="--types")
    if n > current().max_scenes:
        raise MapleInputError(f"{n:,} scenes is more than the limit of {current().max_scenes:,} "
                              f"({how_to_raise('max_scenes')})", field="--n")
    from maple.scene.generator import MIN_DURATION_S

    if not (MIN_DURATION_S <= duration <= 600.0):  # NaN fails too
        raise MapleInputError(f"scene duration must be {MIN_DURATION_S} to 600 s, got {duration}",
                              field="--duration")
    if workers == 0:
        workers = 1 if n < 16 else max(1, min(8, os.cpu_count() or 1))
    check_output_dir(out, "--out")
    stream = generate_scenes(chosen, n, seed, workers=workers, with_report=True,
                             duration_s=duration)  # checks everything before the folder exists
    make_dir(out, "--out")
    summaries = []
    raw = {"collisions": 0, "red_light_runs": 0, "stop_sign_violations": 0}
    final = dict(raw)
    redrawn = 0
    try:
        for scene, report in _progress(stream, n, "generate"):
            save_scene(scene, _scene_path(out, scene.meta.scene_id, fmt))
            summaries.append(_compact(scene_summary(scene, _roles(scene))))
            redrawn += report["attempts"] > 1
            for k in raw:
                raw[k] += report["raw"][k]
                final[k] += report["final"][k]
        agg = _write_set_summary(out, summaries, {"expert_log_violations": final,
                                                  "raw_expert_violations": raw,
                                                  "redrawn_scenes": redrawn})
    except OSError as err:
        raise writing_error(err, out) from None
    typer.echo(format_set_summary(agg))
    typer.echo(f"expert logs:       {final['collisions']} collisions, "
               f"{final['red_light_runs']} red-light runs, {final['stop_sign_violations']} "
               f"stop-sign violations ({redrawn} scenes re-drawn; first draws had "
               f"{raw['collisions']} / {raw['red_light_runs']} / {raw['stop_sign_violations']})")
    typer.echo(f"wrote {n} scenes to {out}")


@scenes_app.command("dagger")
def scenes_dagger(
    checkpoint: Annotated[Path, typer.Option(help="The policy to drive: a run folder or "
                                                  "checkpoint (its training scenes are driven).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder: scene files and "
                                                          "windows.json.")],
    scenes: Annotated[int, typer.Option(min=0, help="Drive the first N training scenes of the "
                                                    "checkpoint's run (0: all).")] = 0,
    branches: Annotated[int, typer.Option(min=1, help="Branch points per drive: the replans "
                                                      "where the ego drifted farthest.")] = 3,
    min_offset: Annotated[float, typer.Option(
        "--min-offset", min=0.0, help="Branch only replans whose offset score (m) reaches "
        "this.")] = 0.5,
    workers: Annotated[int, typer.Option(min=1, help="Processes that drive.")] = 2,
    trust_config: Annotated[bool, typer.Option(
        "--trust-config", help="Build the checkpoint's model even beyond the limits.")] = False,
) -> None:
    """DAgger windows: drive a checkpoint in closed loop on its run's training scenes, branch
    its drives where they drifted from the logged expert, let the expert drive on from there
    and write those windows (train on them with `maple train --set data.extra_windows=OUT`)."""
    from maple.data.recovery import write_windows
    from maple.eval.dagger import DaggerConfig, dagger_windows
    from maple.train.data import load_scenes
    from maple.train.trainer import find_checkpoint, load_model

    if not checkpoint.exists():
        raise MapleInputError("no such checkpoint", source=checkpoint, field="--checkpoint")
    ckpt = find_checkpoint(checkpoint)
    _, cfg = load_model(ckpt, trust_config=trust_config)
    if cfg.data.source != "generator":
        raise MapleInputError("DAgger needs a run trained on the built-in generator (its "
                              "expert labels the drives)", source=ckpt, field="--checkpoint")
    check_output_dir(out, "--out")
    n = cfg.data.scenes if scenes == 0 else min(scenes, cfg.data.scenes)
    pairs = load_scenes("generator", n, cfg.data.seed, cfg.data, with_attempts=True)
    dc = DaggerConfig(branches=branches, min_offset=min_offset, workers=workers)
    bar = _progress(range(len(pairs)), len(pairs), "dagger drives")
    wins = dagger_windows(str(ckpt), [sc for sc, _ in pairs], [a for _, a in pairs], dc,
                          cfg.sample, duration_s=cfg.data.duration_s,
                          trust_config=trust_config, progress=lambda _o: bar.update(1))
    bar.close()
    path = write_windows(out, wins, {"checkpoint": str(ckpt), "scenes": n,
                                     "branches": branches, "min_offset": min_offset})
    typer.echo(f"{sum(len(w) for _, w in wins)} DAgger windows from {n} drives of {ckpt} -> "
               f"{path}")


@scenes_app.command("types")
def scenes_types() -> None:
    """List the generator's scenario types with their ability group."""
    from maple.scene.generator import SCENARIO_TYPES

    for name, spec in SCENARIO_TYPES.items():
        typer.echo(f"{name:<40} {spec.ability.value:<16} {spec.layout}")


@scenes_app.command("import")
def scenes_import(
    path: Annotated[Path, typer.Argument(help="A scenario file / clip folder, or a folder of "
                                              "them.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder for the scene files.")],
    fmt: Annotated[str, typer.Option("--format", help="Source format: av2, womd, "
                                                      "bench2drive, av2-sensor or commonroad "
                                                      "(needs the commonroad extra).")],
    file_format: Annotated[str, typer.Option("--file-format", help="json or json.gz.")
                           ] = "json.gz",
    max_agents: MaxAgents = None,
    max_decompressed_mb: MaxDecompressedMb = None,
) -> None:
    """Import real driving data (Argoverse 2 scenarios and sensor logs, Waymo Open Motion,
    Bench2Drive, CommonRoad) as scenes."""
    from maple.data.importers import FORMATS, import_scenes
    from maple.scene.io import save_scene
    from maple.scene.summary import format_set_summary, format_warnings, scene_summary

    if fmt not in FORMATS:
        raise MapleInputError(f"unknown format {fmt!r} (allowed: {', '.join(FORMATS)})",
                              field="--format")
    if file_format not in ("json", "json.gz"):
        raise MapleInputError(f"unknown file format {file_format!r} (allowed: json, json.gz)",
                              field="--file-format")
    _limits(max_agents, max_decompressed_mb)
    check_output_dir(out, "--out")
    scenes = import_scenes(fmt, path)
    make_dir(out, "--out")
    summaries = []
    try:
        for scene in _progress(scenes, len(scenes), "import"):
            p = save_scene(scene, _scene_path(out, scene.meta.scene_id, file_format))
            summaries.append(scene_summary(scene, _roles(scene)))
            typer.echo(f"{scene.meta.scene_id} -> {p}")
            for line in format_warnings(summaries[-1]):
                typer.echo("  " + line)
        agg = _write_set_summary(out, summaries)
    except OSError as err:
        raise writing_error(err, out) from None
    typer.echo(format_set_summary(agg))


@scenes_app.command("info")
def scenes_info(
    path: Annotated[Path, typer.Argument(help="A scene file or a folder of scene files.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of text.")
                       ] = False,
    max_agents: MaxAgents = None,
    max_decompressed_mb: MaxDecompressedMb = None,
) -> None:
    """Agents by type and role, duration, map elements, scenario type and ability."""
    from maple.scene.io import load_scene, no_scene_files_error, scene_files
    from maple.scene.summary import format_set_summary, format_summary, scene_summary, set_summary

    _limits(max_agents, max_decompressed_mb)

    files = scene_files(path)
    if not files:
        raise no_scene_files_error(path)
    summaries = []
    for f in files:
        scene = load_scene(f)
        summaries.append(scene_summary(scene, _roles(scene)))
    if as_json:
        doc = summaries[0] if len(summaries) == 1 and path.is_file() else {
            "scenes": summaries, "summary": set_summary(summaries)}
        typer.echo(json.dumps(doc, indent=2))
        return
    for s in summaries:
        typer.echo(format_summary(s))
        typer.echo("")
    if len(summaries) > 1:
        typer.echo(format_set_summary(set_summary(summaries)))


@scenes_app.command("render")
def scenes_render(
    path: Annotated[Path, typer.Argument(help="A scene file.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="PNG file to write.")
                      ] = Path("scene.png"),
    step: Annotated[int | None, typer.Option(
        "--step", help="Time step to draw (default: the first training window's current "
                       "frame).")] = None,
    view: Annotated[str, typer.Option("--view", help="ego (window around the ego) or map "
                                                     "(whole map).")] = "ego",
    span: Annotated[float, typer.Option("--span", min=5.0, help="Window size in metres for "
                                                                "--view ego.")] = 120.0,
    size: Annotated[int, typer.Option("--size", min=64, max=8192, help="Image size in px.")
                    ] = 1024,
    max_agents: MaxAgents = None,
    max_decompressed_mb: MaxDecompressedMb = None,
) -> None:
    """Draw a scene top-down into a PNG for a quick look."""
    from maple.scene.io import load_scene
    from maple.scene.render import render_scene

    if view not in ("ego", "map"):
        raise MapleInputError(f"unknown view {view!r} (allowed: ego, map)", field="--view")
    if output.suffix.lower() != ".png":
        raise MapleInputError("output must be a .png file", source=output)
    check_output_file(output, "--output")
    _limits(max_agents, max_decompressed_mb)
    scene = load_scene(path)
    if step is None:
        step = _default_step(scene)
    if not 0 <= step < scene.num_steps:
        raise MapleInputError(f"step {step} out of range 0..{scene.num_steps - 1}",
                              field="--step")
    try:
        render_scene(scene, output, step=step, size=size, view=view, span=span,
                     roles=_role_codes(scene, step))
    except OSError as err:
        raise writing_error(err, output) from None
    typer.echo(f"wrote {output}")


# --------------------------------------------------------------------------------------------
# Roles as the training windows see them (ego / reactive / background / dropped).


def _default_step(scene) -> int:
    from maple.data.config import SampleConfig
    from maple.data.samples import valid_windows

    ts = valid_windows(scene, SampleConfig())
    return int(ts[0]) if len(ts) else 0


def _role_codes(scene, step: int):
    """ROLE_* code per scene agent at ``step``, as the sample window at ``step`` assigns them."""
    import numpy as np

    from maple.data.config import SampleConfig
    from maple.data.samples import select_agents
    from maple.scene.render import ROLE_BACKGROUND, ROLE_DROPPED, ROLE_EGO, ROLE_REACTIVE

    cfg = SampleConfig()
    slots = select_agents(scene, step, cfg)
    codes = np.full(scene.agents.num_agents, ROLE_DROPPED, dtype=np.int64)
    for slot, idx in enumerate(slots.tolist()):
        if idx < 0:
            continue
        codes[idx] = (ROLE_EGO if slot == 0 else ROLE_REACTIVE if slot <= cfg.num_reactive
                      else ROLE_BACKGROUND)
    return codes


def _roles(scene):
    import numpy as np

    from maple.scene.render import ROLE_NAMES

    codes = _role_codes(scene, _default_step(scene))
    return np.array([ROLE_NAMES[int(c)] for c in codes], dtype=object)


_register()


def main() -> None:
    """Runs the CLI: a mistake in the input (:class:`MapleError`, or a usage error such as a
    bad option value) prints one line ``error: ...`` and exits 2, never a traceback."""
    from typer.exceptions import Abort, TyperException

    try:
        rc = app(standalone_mode=False)
    except MapleError as err:
        _err(str(err))
        sys.exit(2)
    except (KeyboardInterrupt, Abort):
        _err("interrupted")
        sys.exit(130)
    except TyperException as err:  # click's usage errors: one line, not a usage box
        ctx = getattr(err, "ctx", None)
        if type(err).__name__ == "NoArgsIsHelpError":  # bare `maple` / `maple scenes`: help
            typer.echo(err.format_message(), err=True)
        else:
            hint = f" (see `{ctx.command_path} --help`)" if ctx is not None else ""
            _err(" ".join(err.format_message().split()) + hint)
        sys.exit(getattr(err, "exit_code", 2))
    if isinstance(rc, int) and rc:
        sys.exit(rc)


if __name__ == "__main__":
    main()

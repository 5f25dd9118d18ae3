"""The `maple-workbench` command line (Rerun recordings and the viser app build on this)."""

from __future__ import annotations

import sys

import typer

from maple.errors import MapleError

app = typer.Typer(
    name="maple-workbench",
    help="Debugging workbench for MAPLE latent rollouts (Rerun recordings, viser web app).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


@app.command("versions")
def versions() -> None:
    """Print the versions of the viewer libraries the workbench is built on."""
    import rerun
    import viser

    import maple

    typer.echo(f"maple {maple.__version__}, rerun-sdk {rerun.__version__}, viser "
               f"{viser.__version__}")


def main() -> None:
    try:
        app()
    except MapleError as err:
        typer.echo(f"error: {err}", err=True)
        sys.exit(2)


if __name__ == "__main__":
    main()

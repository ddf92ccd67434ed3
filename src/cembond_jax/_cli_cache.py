"""``cembond cache info`` and ``cembond cache clear``: the persistent compilation cache."""

from __future__ import annotations

import typer

cache_app = typer.Typer(
    help="The persistent JAX compilation cache (on by default; --no-cache or "
    "CEMBOND_NO_CACHE=1 turns it off).",
    no_args_is_help=True,
)


def _mb(n: int) -> str:
    return f"{n / 1e6:.1f} MB"


@cache_app.command("info")
def info_cmd() -> None:
    """Path, size and number of entries of the cache (per versions subfolder)."""
    from ._cache import cache_info

    info = cache_info()
    state = "off (CEMBOND_NO_CACHE)" if info["disabled_by_env"] else "on"
    typer.echo(f"cache: {state}")
    typer.echo(f"path: {info['current']}")
    typer.echo(f"root: {info['root']}")
    typer.echo(f"size: {_mb(info['bytes'])} in {info['entries']} entries")
    for s in info["subfolders"]:
        mark = "* " if s["current"] else "  "
        typer.echo(f"{mark}{s['name']}: {_mb(s['bytes'])}, {s['entries']} entries")


@cache_app.command("clear")
def clear_cmd() -> None:
    """Delete the cached programs (only our own versions subfolders are ever removed)."""
    from ._cache import clear_cache

    out = clear_cache()
    typer.echo(f"removed {len(out['removed'])} subfolders ({_mb(out['bytes'])}, "
               f"{out['entries']} entries) from {out['root']}")
    if out["kept"]:
        typer.echo(f"left alone (not ours): {', '.join(out['kept'])}")


def register(app: typer.Typer) -> None:
    app.add_typer(cache_app, name="cache")

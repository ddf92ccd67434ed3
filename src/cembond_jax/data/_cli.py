"""``cembond data check`` and ``cembond data convert`` (docs/data.md §6).

Bad data raises :class:`~cembond_jax.UserError`; ``cembond_jax.cli.main`` prints it as
``error: …`` and exits with 2. Data warnings are printed as ``warning: …`` on stderr.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .._errors import print_warnings


def register(app: typer.Typer) -> None:
    """Add the ``data`` sub-command group to the ``cembond`` app."""
    data = typer.Typer(
        help=(
            "Measurement data: validate ic_time.csv / strength.csv / samples.csv files and "
            "campaign folders, and convert raw sample records into the tables "
            "(formats: docs/data.md)."
        ),
        no_args_is_help=True,
    )

    @data.command("check")
    def check(
        path: Annotated[
            Path,
            typer.Argument(
                help="A CSV file (ic_time, strength or samples; told apart by the header) or a "
                "campaign folder / campaign.toml.",
                show_default=False,
            ),
        ],
    ) -> None:
        """Validate a data file or campaign and print a summary of what was read."""
        from ._campaign import read_campaign_full
        from ._convert import convert_samples
        from ._read import read_ic, read_strength, sniff_kind
        from ._summary import (
            summarize_campaign,
            summarize_conversion,
            summarize_ic,
            summarize_strength,
        )
        from ._validate import fail

        with print_warnings() as caught:
            if not path.exists():
                fail(str(path), "no such file or folder")
            if path.is_dir() or path.suffix == ".toml":
                text = summarize_campaign(*read_campaign_full(path))
            else:
                kind = sniff_kind(path)
                if kind == "samples":
                    text = summarize_conversion(convert_samples(path))
                elif kind == "strength":
                    text = summarize_strength(read_strength(path))
                else:
                    text = summarize_ic(read_ic(path))
            print(text)
        n_warn = len(caught)
        print(
            f"ok: {path} is valid"
            + (f" ({n_warn} warning{'s' if n_warn > 1 else ''})" if n_warn else "")
        )

    @data.command("convert")
    def convert(
        samples: Annotated[
            Path,
            typer.Argument(
                help="A samples.csv of raw records.",
                show_default=False,
            ),
        ],
        out: Annotated[
            Path,
            typer.Option(
                "--out",
                help="Folder for ic_time.csv and strength.csv (created if needed; other "
                "files in it are left alone).",
                show_default=False,
            ),
        ],
        T_C: Annotated[
            float | None,
            typer.Option(  # noqa: N803
                "--T-C",
                help="Temperature (°C) for rows without T_C (default: 20, with a warning).",
                show_default=False,
            ),
        ] = None,
        mass_resolution_g: Annotated[
            float,
            typer.Option(
                "--mass-resolution-g",
                help="Balance resolution (g): evaporated water may exceed "
                "the initial water by 1.5 resolutions (rounding; I_c set to 1).",
            ),
        ] = 0.01,
        overwrite: Annotated[
            bool,
            typer.Option("--overwrite", help="Replace existing tables cembond did not write."),
        ] = False,
        strength_rows: Annotated[
            str,
            typer.Option(
                "--strength-rows",
                help="'sample': one strength row per sample (with its own I_c "
                "and t_h); 'mean': replicate means, sds and counts.",
            ),
        ] = "sample",
    ) -> None:
        """Convert raw samples.csv records into ic_time.csv and strength.csv."""
        from .._outputs import OutputPlan
        from ._convert import conversion_paths, convert_samples, write_conversion
        from ._summary import summarize_conversion

        plan = OutputPlan("data convert", overwrite=overwrite, inputs=[samples])
        conversion_paths(out, plan)
        with print_warnings():
            conv = convert_samples(
                samples, T_C=T_C, mass_resolution_g=mass_resolution_g, strength_rows=strength_rows
            )
            ic_path, st_path = write_conversion(conv, out, plan=plan)
            print(summarize_conversion(conv))
        print(f"wrote {ic_path} ({len(conv.ic)} rows) and {st_path} ({len(conv.strength)} rows)")

    app.add_typer(data, name="data")

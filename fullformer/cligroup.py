"""The click group class of every toolkit command line (`fullformer`, `fullformer-curate`, `fullformer-prep`).

What it adds to ``click.Group``: an output that cannot be written (a read-only folder, a full disk, a file
where a folder should be; :data:`fullformer.fileio.OUTPUT_ERRNOS`) and a run folder that another process
holds (:class:`fullformer.runlock.RunLockedError`) end the command with a one-line error naming the file and
the cause (exit code 1), never with a traceback, whichever subcommand met it.
"""
from __future__ import annotations

import click


class ToolkitGroup(click.Group):
    """``click.Group`` that reports user-fixable output problems as clean errors (see the module)."""

    def invoke(self, ctx):
        from .fileio import OUTPUT_ERRNOS, OutputError
        from .runlock import RunLockedError

        try:
            return super().invoke(ctx)
        except RunLockedError as exc:
            raise click.ClickException(str(exc)) from exc
        except OSError as exc:
            if isinstance(exc, OutputError):
                raise click.ClickException(str(exc)) from exc
            if getattr(exc, "errno", None) not in OUTPUT_ERRNOS:
                raise
            # Not from the atomic writers (a log file, a folder made by hand): it may be a read or a write.
            where = " -> ".join(str(f) for f in (exc.filename, exc.filename2) if f is not None) or "writing an output"
            raise click.ClickException(f"{where}: {exc.strerror}") from exc

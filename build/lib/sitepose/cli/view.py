"""``sitepose view``: a live site page in the browser, fed by the stages' outputs or replaying them."""

from __future__ import annotations

from pathlib import Path

import typer

from sitepose.errors import InputError

STREAM_HELP = ("Outputs to show, NAME=PATH or PATH (name from the file): markers track / keypoints predict / "
               "ergo video poses.jsonl / safety alerts JSONL, scan process JSON or JSONL, an MCAP recording "
               "(replay), a folder of clouds or of overlay images.")


def _specs(streams: list[str], points: list[str], frames: list[str], site) -> list:
    from sitepose.view.sources import SourceSpec

    specs = [SourceSpec(s.name, s.out, s.kind, s.points, s.frames, s.command, s.machine, cwd=s.cwd)
             for s in site.sources]
    names = {s.name for s in specs}
    for item in streams:
        name, _, path = item.rpartition("=") if "=" in item else ("", "", item)
        name = name or Path(path).stem.replace(".", "_")[:40] or "source"
        base, k = name, 2
        while name in names:
            name, k = f"{base}_{k}", k + 1
        names.add(name)
        specs.append(SourceSpec(name, path))
    for opt, values in (("--points", points), ("--frames", frames)):
        for item in values:
            name, _, folder = item.rpartition("=")
            if not name or name not in names:
                raise InputError(f"{opt}: {item!r}: expected NAME=FOLDER with NAME one of {sorted(names)}")
            spec = next(s for s in specs if s.name == name)
            if opt == "--points":
                spec.points = folder
            else:
                spec.frames = folder
    return specs


def view(
    streams: list[str] = typer.Argument(None, help=STREAM_HELP),
    site: Path = typer.Option(None, "--site", help="Site YAML: sources (with commands to run), thresholds, "
                                                   "machines' placement, utilities."),
    replay: bool = typer.Option(False, "--replay", help="Replay the files from their start instead of following "
                                                        "them from now."),
    speed: float = typer.Option(1.0, "--speed", help="Replay speed (1 = real time, by the records' t_s)."),
    step: bool = typer.Option(False, "--step", help="Replay one record per click on Step (or {op: step})."),
    points: list[str] = typer.Option([], "--points", help="NAME=FOLDER: clouds of that source (scan process "
                                                          "--ply-dir), newest shown."),
    frames: list[str] = typer.Option([], "--frames", help="NAME=FOLDER: overlay images of that source "
                                                          "(keypoints predict --overlay DIR), newest shown."),
    host: str = typer.Option("127.0.0.1", "--host", help="Address to bind; any non-loopback address needs a token."),
    port: int = typer.Option(8765, "--port", min=0, max=65535, help="Port (0: any free one)."),
    token: str = typer.Option(None, "--token", help="Access token (>= 16 characters); generated and printed for a "
                                                    "non-loopback bind when not given.", envvar="SITEPOSE_VIEW_TOKEN"),
    max_points: int = typer.Option(30000, "--max-points", min=100, max=2_000_000,
                                   help="Points sent per cloud (decimated evenly)."),
    history_s: float = typer.Option(300.0, "--history-s", min=1.0, help="Seconds of arm history in the plot."),
    machine: str = typer.Option(None, "--machine", help="Machine preset or YAML (default: the site's, else the "
                                                        "stage's)."),
    no_safety: bool = typer.Option(False, "--no-safety", help="Do not run the safety join on the live streams."),
) -> None:
    """Serve a live page of the site: 3D workspace, arm angles, camera, workers, alerts, sources' health."""
    import asyncio

    from sitepose.cli.safety import geometry_lookup
    from sitepose.safety.records import read_records
    from sitepose.safety.site import load_site
    from sitepose.view.app import ViewRunner, needs_token

    if not (speed > 0):
        raise InputError(f"--speed: must be > 0, got {speed}")
    s = load_site(site)
    specs = _specs(streams or [], points, frames, s)
    if not specs:
        raise InputError("streams: give at least one output to show, or a --site with sources")
    if replay:
        for sp in specs:
            if sp.out and not sp.out.endswith(".mcap"):
                p = Path(sp.out)
                if p.is_dir():
                    raise InputError(f"{p}: a folder cannot be replayed; give it with --points or --frames")
                read_records(p)  # a missing or malformed file fails here, as one line
    tok = needs_token(host, token)
    runner = ViewRunner(specs, s, geometry_lookup(machine), host=host, port=port, token=tok, replay=replay,
                        speed=speed, stepped=step, max_points=max_points, history_s=history_s,
                        live_safety=not no_safety)

    async def main():
        try:
            bound = await runner.start()
        except OSError as exc:
            raise InputError(f"--port: cannot bind {host}:{port}: {exc.strerror or exc}") from None
        shown = f"[{host}]" if ":" in host else host
        url = f"http://{shown}:{bound}/" + (f"?token={tok}" if tok else "")
        typer.echo(f"sitepose view: {len(specs)} source(s) at {url}", err=True)
        if tok and token is None:
            typer.echo(f"token (generated): {tok}", err=True)
        try:
            while True:
                await asyncio.sleep(1.0)
                for line in runner.failed_tasks():
                    typer.echo(f"warning: {line}", err=True)
                    runner._tasks = [t for t in runner._tasks if not (t.done() and not t.cancelled()
                                                                      and t.exception() is not None)]
        finally:
            await runner.stop()

    try:
        asyncio.run(main())
    except KeyboardInterrupt:
        typer.echo("sitepose view: stopped", err=True)

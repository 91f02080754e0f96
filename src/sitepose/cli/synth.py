"""``sitepose synth``: synthetic data with exact truth (images; other generators add their commands here)."""

from __future__ import annotations

from pathlib import Path

import typer

from sitepose.cli import synth_scan
from sitepose.cli._common import new_app, progress

app = new_app("sitepose synth")


@app.command("images")
def images(
    n: int = typer.Option(..., "--n", help="Number of images."),
    out: Path = typer.Option(..., "--out", help="Output folder: OUT/images/*.png and OUT/annotations.json."),
    style: str = typer.Option("site", "--style", help="site (excavators outdoors) or lab (KUKA arm with bucket)."),
    seed: int = typer.Option(0, "--seed", help="Base seed; image i uses seed [SEED, i]."),
    size: str = typer.Option("256", "--size", help="Image size: N (square) or WxH, pixels."),
    machines: str = typer.Option("1", "--machines", help="Machines per image: N or a range LOW-HIGH "
                                "(0: an empty site, a negative for the detector)."),
    distance: str = typer.Option("", "--distance", help="Camera distance range, m (site 5-40, lab 10)."),
    height: str = typer.Option("", "--height", help="Camera height range, m (site 1-10, lab 1.2-3)."),
    preset: list[str] = typer.Option([], "--preset", help="Machine preset or YAML (repeat for several)."),
    hard: str = typer.Option("all", "--hard", help="Hard cases: all, none, or a comma list of "
                             "occlusion,truncation,blur,noise,jpeg,low_sun,haze."),
    hard_prob: float = typer.Option(0.2, "--hard-prob", help="Probability of each enabled hard case per image."),
    hfov: float = typer.Option(0.0, "--hfov", help="Fixed horizontal field of view, deg (0: from the fill)."),
    workers_max: int = typer.Option(3, "--workers-max", help="Most people standing around per image."),
    gripper: float = typer.Option(0.1, "--gripper", help="Fraction of machines with a gripper instead of a bucket."),
    shadows: float = typer.Option(0.0, "--shadows", help="Fraction of images with cast sun shadows (3x slower)."),
    sequence: int = typer.Option(0, "--sequence", help="Frames per dig cycle: image i is frame i mod L of "
                                 "sequence i // L, fixed camera and site (0: independent still images)."),
    image_format: str = typer.Option("png", "--format", help="png or jpg."),
    placement: str = typer.Option("beside", "--placement", help="Other machines: beside the main one in view, or "
                                  "around it anywhere (the earlier rule; most fall outside the image)."),
    jobs: int = typer.Option(0, "--jobs", help="Worker processes (0: one per CPU core)."),
    randomise: bool = typer.Option(False, "--randomise", help="Domain randomisation: machine colours and "
                                   "textures, real photographs as backgrounds, lighting, blur, noise, JPEG "
                                   "(same scenes and annotations as the plain renders)."),
) -> None:
    """Render excavator images with exact 2D/3D keypoints and write COCO keypoint annotations."""
    from sitepose.synthetic.images import HARD_CASES, SynthOptions, parse_range, parse_size, write_dataset

    w, h = parse_size(size)
    hard_cases = HARD_CASES if hard == "all" else () if hard == "none" else tuple(
        s.strip() for s in hard.split(",") if s.strip())
    opts = SynthOptions(
        style=style, width_px=w, height_px=h, machines=parse_range(machines, "machines", integer=True),
        distance_m=parse_range(distance, "distance") if distance else None,
        height_m=parse_range(height, "height") if height else None,
        presets=tuple(preset) or None, hard=hard_cases, hard_prob=hard_prob,
        fixed_hfov_deg=hfov or None, workers_max=workers_max, gripper_prob=gripper, shadow_prob=shadows,
        sequence_frames=sequence,
        image_format=image_format, placement=placement, randomise=randomise,
    )
    if n < 1:
        from sitepose.errors import InputError

        raise InputError(f"--n: must be >= 1, got {n}")
    with progress() as bar:
        task = bar.add_task("rendering", total=n)
        path = write_dataset(out, n, opts, seed=seed, workers=jobs,
                             on_progress=lambda k: bar.update(task, completed=k))
    typer.echo(f"wrote {n} images and {path}")


app.command("scan")(synth_scan.scan)

"""``sitepose synth``: synthetic data with exact truth (images; other generators add their commands here)."""

from __future__ import annotations

from pathlib import Path

import typer

from sitepose.cli import synth_scan
from sitepose.cli._common import check_choice, check_range, new_app, progress, renamed_options

app = new_app("sitepose synth")


@app.command("images")
@renamed_options(size="size_px", distance="distance_m", height="height_m", preset="machine", hfov="hfov_deg",
                 workers_max="max_people")
def images(
    n: int = typer.Option(..., "--n", help="Number of images."),
    out: Path = typer.Option(..., "--out", help="Output folder: OUT/images/*.png and OUT/annotations.json."),
    style: str = typer.Option("site", "--style", help="site (excavators outdoors) or lab (KUKA arm with bucket)."),
    seed: int = typer.Option(0, "--seed", help="Base seed; image i uses seed [SEED, i]."),
    size: str = typer.Option("256", "--size-px", help="Image size: N (square) or WxH, pixels."),
    machines: str = typer.Option("1", "--machines", help="Machines per image: N or a range LOW-HIGH "
                                "(0: an empty site, a negative for the detector)."),
    distance: str = typer.Option("", "--distance-m", help="Camera distance range, m (site 5-40, lab 10)."),
    height: str = typer.Option("", "--height-m", help="Camera height range, m (site 1-10, lab 1.2-3)."),
    machine: list[str] = typer.Option([], "--machine", help="Machine preset or YAML (repeat for several)."),
    hard: str = typer.Option("all", "--hard", help="Hard cases: all, none, or a comma list of "
                             "occlusion,truncation,blur,noise,jpeg,low_sun,haze."),
    hard_prob: float = typer.Option(0.2, "--hard-prob", help="Probability of each enabled hard case per image."),
    hfov: float = typer.Option(0.0, "--hfov-deg", help="Fixed horizontal field of view, deg (0: from the fill)."),
    max_people: int = typer.Option(3, "--max-people", help="Most people standing around per image."),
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
    """Render excavator images with exact 2D/3D keypoints and write COCO keypoint annotations.

    Each image's annotations are appended to OUT/annotations.partial.jsonl as it is written, so a killed run
    keeps what it did; OUT/annotations.json is written whole at the end and the partial file removed.
    """
    from sitepose.io.results import JsonlWriter, check_output_dir
    from sitepose.synthetic.images import HARD_CASES, SynthOptions, parse_range, parse_size, write_dataset

    check_range("--n", n, 1, 10_000_000)
    check_choice("--style", style, ("site", "lab"))
    check_choice("--format", image_format, ("png", "jpg"))
    check_choice("--placement", placement, ("beside", "around"))
    check_range("--hard-prob", hard_prob, 0, 1)
    check_range("--hfov-deg", hfov, 0, 170)
    check_range("--max-people", max_people, 0, 50)
    check_range("--gripper", gripper, 0, 1)
    check_range("--shadows", shadows, 0, 1)
    check_range("--sequence", sequence, 0, 100_000)
    check_range("--jobs", jobs, 0, 256)
    w, h = parse_size(size)
    hard_cases = HARD_CASES if hard == "all" else () if hard == "none" else tuple(
        s.strip() for s in hard.split(",") if s.strip())
    opts = SynthOptions(
        style=style, width_px=w, height_px=h, machines=parse_range(machines, "machines", integer=True),
        distance_m=_finite_range(parse_range(distance, "--distance-m"), "--distance-m") if distance else None,
        height_m=_finite_range(parse_range(height, "--height-m"), "--height-m") if height else None,
        presets=tuple(machine) or None, hard=hard_cases, hard_prob=hard_prob,
        fixed_hfov_deg=hfov or None, workers_max=max_people, gripper_prob=gripper, shadow_prob=shadows,
        sequence_frames=sequence,
        image_format=image_format, placement=placement, randomise=randomise,
    )
    check_output_dir(out)
    out.mkdir(parents=True, exist_ok=True)
    partial = out / "annotations.partial.jsonl"
    with JsonlWriter(partial, fsync=False) as log, progress() as bar:
        task = bar.add_task("rendering", total=n)
        path = write_dataset(out, n, opts, seed=seed, workers=jobs,
                             on_progress=lambda k: bar.update(task, completed=k),
                             on_result=lambda i, rec, anns: log.write({"index": i, "image": rec,
                                                                       "annotations": anns}))
    partial.unlink(missing_ok=True)
    typer.echo(f"wrote {n} images and {path}")


def _finite_range(r: tuple[float, float], option: str) -> tuple[float, float]:
    for v in r:
        check_range(option, v, 0, 10_000)
    return r


app.command("scan")(synth_scan.scan)

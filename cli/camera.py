"""``catavs camera import`` and ``catavs camera calibrate``: real cameras' calibrations."""

from __future__ import annotations

import re
from pathlib import Path

import typer
import yaml

from catavs.errors import CatavsError

app = typer.Typer(help="Real cameras: import a calibration file, or calibrate from checkerboard images.",
                  no_args_is_help=True)


def _block_text(block: dict, source: str) -> str:
    head = f"# scenario camera block from {source} (catavs camera import)\n"
    return head + yaml.safe_dump({"camera": block}, sort_keys=False)


@app.command("import")
def import_(
    file: Path = typer.Argument(..., help="OpenCV omnidir (.yaml/.xml, cv::FileStorage) or Kalibr camchain (.yaml)"),
    out: Path | None = typer.Option(None, "-o", "--out", help="write the camera block here (default: stdout)"),
    width: int | None = typer.Option(None, "--width", min=1, help="image width (px), where the file has none"),
    height: int | None = typer.Option(None, "--height", min=1, help="image height (px), where the file has none"),
) -> None:
    """Turn a calibration file into the scenario ``camera`` block (``mirror: unified``).

    Example: catavs camera import omni_calib.yaml -o camera.yaml
    """
    from catavs.calibration import read_calibration

    cal = read_calibration(file, width, height)
    cal.camera()  # the model accepts it (one clear line otherwise)
    text = _block_text(cal.camera_block(), str(file))
    if out is None:
        typer.echo(text, nl=False)
        return
    try:
        out.write_text(text)
    except OSError as err:
        raise CatavsError(f"-o {out}: cannot write ({err.strerror})") from None
    typer.echo(f"wrote {out} (xi {cal.xi:.6g}, f_x {cal.fx_px:.6g} px, f_y {cal.fy_px:.6g} px, "
               f"centre ({cal.cx_px:.6g}, {cal.cy_px:.6g}) px, k1 {cal.k1:.4g})")


def _pattern(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m or int(m.group(1)) < 2 or int(m.group(2)) < 2:
        raise CatavsError(f"--pattern {text!r}: expected COLSxROWS inner corners, e.g. 9x7")
    return int(m.group(1)), int(m.group(2))


@app.command("calibrate")
def calibrate(
    images: list[Path] = typer.Argument(..., help="checkerboard images (any format OpenCV reads)"),
    pattern: str = typer.Option(..., "--pattern", help="inner corners COLSxROWS, e.g. 9x7"),
    square_m: float = typer.Option(..., "--square-m", help="side of a square (m)"),
    out: Path = typer.Option(Path("omni-calibration.yaml"), "-o", "--out",
                             help="OpenCV file (.yaml/.yml/.xml); the Kalibr camchain goes beside it"),
    skew: bool = typer.Option(False, "--skew/--no-skew", help="estimate the skew (Kalibr's model has none)"),
) -> None:
    """Calibrate the unified model with distortion from checkerboard images (cv2.omnidir); print
    the reprojection error; write the OpenCV file and the Kalibr camchain (``<out>-camchain.yaml``).

    Example: catavs camera calibrate shots/*.png --pattern 9x7 --square-m 0.03 -o omni.yaml
    """
    import cv2

    from catavs.calibration import write_kalibr, write_opencv
    from catavs.calibration.calibrate import calibrate_omnidir

    cols_rows = _pattern(pattern)
    if not square_m > 0:
        raise CatavsError(f"--square-m {square_m}: must be > 0")
    if out.suffix.lower() not in (".yaml", ".yml", ".xml"):
        raise CatavsError(f"-o {out}: an OpenCV calibration file ends in .yaml, .yml or .xml")
    loaded = []
    for p in images:
        im = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) if p.is_file() else None
        if im is None:
            raise CatavsError(f"{p}: not an image OpenCV can read")
        loaded.append(im)
    res = calibrate_omnidir(loaded, cols_rows, square_m, fix_skew=not skew, names=[p.name for p in images])
    cal = res.calibration
    camchain = out.with_name(out.stem + "-camchain.yaml")
    write_opencv(out, cal)
    if cal.skew_px == 0:
        write_kalibr(camchain, cal)
    dropped = f" (dropped as outliers: {', '.join(images[i].name for i in res.rejected)})" if res.rejected else ""
    typer.echo(f"board found in {len(images) - len(res.no_board)}/{len(images)} images, {len(res.used)} used{dropped}")
    typer.echo(f"reprojection error (rms): {cal.rms_px:.4f} px")
    typer.echo(f"xi {cal.xi:.6g}  f_x {cal.fx_px:.6g} px  f_y {cal.fy_px:.6g} px  centre ({cal.cx_px:.6g}, "
               f"{cal.cy_px:.6g}) px  skew {cal.skew_px:.4g}  k1 {cal.k1:.5g}  k2 {cal.k2:.5g}  "
               f"p1 {cal.p1:.5g}  p2 {cal.p2:.5g}")
    typer.echo(f"wrote {out}" + (f" and {camchain}" if cal.skew_px == 0 else " (no camchain: Kalibr has no skew)"))

"""The inner wall's step edge on independently drawn drums (tests/_frames.ring_drum), the
ellipse, geometry by hand and the camera roll.

The scenes are drawn here with supersampling, so the true step edge is known to sub-pixel
precision; none of drumpiv's renderers is used.
"""

import math
import tomllib

import numpy as np
import pytest
from _frames import ring_drum, write_images

from drumpiv.camera.calibration import (
    LEVEL_UNKNOWN,
    read_calibration,
    roll_from_level_line,
    roll_from_plumb_line,
    validate_calibration,
    write_calibration,
)
from drumpiv.camera.drum_frame import DrumFrame
from drumpiv.camera.rim import detect_drum, find_rim
from drumpiv.cli import main
from drumpiv.errors import InputError

C, R = (321.37, 238.81), 201.3
STYLES = {
    # the issue's drum: a plain ring 12 mm wide outside the wall of a 280 mm drum
    "bright-12mm": dict(ring_px=R * 12 / 140),
    "bright-thin": dict(ring_px=4.0),
    "dark": dict(style="dark"),
    "none-in-frame": dict(style="none", frame=True),
    "ribs": dict(teeth=60, tooth_px=R * 1.5 / 140),  # 1.5 mm ribs, R at their base
    "frame-bolts": dict(frame=True),
    "gradient-glare": dict(gradient=0.5, glare=True),
    "grain-layers": dict(layers_px=8.0),
    "overfilled": dict(fill_c_px=-60.0),
    "underfilled": dict(fill_c_px=80.0),
}


@pytest.mark.parametrize("name", list(STYLES))
def test_step_edge_to_0p3_px_in_every_style(name):
    fit = find_rim(ring_drum(center=C, radius=R, **STYLES[name]))
    assert abs(fit.radius_px - R) < 0.3, fit
    assert math.hypot(fit.center_px[0] - C[0], fit.center_px[1] - C[1]) < 0.3, fit
    assert fit.axis_ratio == 1.0  # round rims stay circles


def test_issue_drum_1280x720_ring_outside_the_wall():
    """R = 345.5 px step (25 -> 110 grey) inside a 12 mm ring: not the ring's outer edge."""
    center, radius = (640.2, 360.4), 345.5
    img = ring_drum((720, 1280), center, radius, ring_px=radius * 12 / 140, ss=2, seed=3)
    fit = find_rim(img)
    assert abs(fit.radius_px - radius) < 0.3
    assert math.hypot(fit.center_px[0] - center[0], fit.center_px[1] - center[1]) < 0.3


@pytest.mark.parametrize("q,angle", [(0.98, 25.0), (0.985, -50.0)])
def test_ellipse_axis_ratio_and_angle(q, angle):
    img = ring_drum(center=C, radius=R, axis_ratio=q, ellipse_angle_deg=angle)
    d = detect_drum(img, drum_diameter_m=0.28)
    assert d.axis_ratio == pytest.approx(q, abs=0.002)
    assert ((d.ellipse_angle_deg - angle + 90) % 180 - 90) == pytest.approx(0.0, abs=3.0)
    assert d.radius_px == pytest.approx(R, abs=0.5)
    # the frame maps the drum's wall circle onto the drawn (elliptical) step edge
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    x, y = d.to_image(0.14 * np.cos(ang), 0.14 * np.sin(ang))
    truth = DrumFrame(C, R, 0.14 / R, axis_ratio=q, ellipse_angle_deg=angle)
    xt, yt = truth.to_image(0.14 * np.cos(ang), 0.14 * np.sin(ang))
    assert np.hypot(x - xt, y - yt).max() < 0.6


@pytest.mark.parametrize("q,angle,fill_c_px,noise,jpeg_quality", [
    (0.9925, 87.0, 10.0, 3.0, 50), (0.9925, 20.0, 10.0, 8.0, 40), (0.993, -40.0, 30.0, 5.0, 40)])
def test_ellipse_of_a_wall_seen_on_the_bed_arc_only(q, angle, fill_c_px, noise, jpeg_quality):
    """The ring as dark as the empty drum: the wall is seen only where the bed ends, and on
    that arc under JPEG a circle fits as well as the ellipse (it came out round, 0.4-0.8 % R
    off-centre, up to +1.5 % in radius); the ring's outer edge around it closes the ellipse."""
    c, r = (311.5, 173.9), 143.5
    img = ring_drum(shape=(360, 640), center=c, radius=r, ring_px=12.0,
                    levels=(20.0, 20.0, 150.0), axis_ratio=q, ellipse_angle_deg=angle,
                    fill_c_px=fill_c_px, noise=noise, jpeg_quality=jpeg_quality)
    fit = find_rim(img)
    assert abs(fit.axis_ratio - q) < 0.001, fit
    assert abs(fit.radius_px / r - 1) < 0.003, fit  # the major semi-axis
    assert math.dist(fit.center_px, c) < 0.003 * r, fit


def test_no_ring_and_no_bed_on_the_wall_is_refused_naming_the_options():
    """The empty drum as dark as the background and no grains on the wall: nothing to fit."""
    img = ring_drum(center=C, radius=R, style="none", fill_c_px=250.0, glare=True)
    with pytest.raises(InputError, match=r"--center-px X,Y --radius-px R"):
        find_rim(img)


@pytest.mark.parametrize("fill_c_px", [-60.0, 80.0])
def test_no_ring_fitted_on_the_bed_arc_alone(fill_c_px):
    fit = find_rim(ring_drum(center=C, radius=R, style="none", fill_c_px=fill_c_px))
    assert abs(fit.radius_px - R) < 0.3
    assert math.hypot(fit.center_px[0] - C[0], fit.center_px[1] - C[1]) < 0.3
    assert fit.arc_deg < 300  # the empty arc carried nothing


def test_roll_from_a_drawn_level_surface_and_plumb_line():
    """A level bed (surface_deg = 0) on a camera rolled by +3 deg: the top of the bed, read off
    the image, is a level line; its two points give roll_deg = +3 (horizon turned CCW)."""
    img = ring_drum(center=C, radius=R, surface_deg=0.0, fill_c_px=0.0, roll_deg=3.0, noise=0.0)
    pts = []
    for x in (C[0] - 120, C[0] + 120):
        col = img[:, int(round(x))]
        rows = np.nonzero(col > 130.0)[0]  # grains (~165), not the ring (110)
        rows = rows[np.abs(rows - C[1]) < 100]
        pts += [round(x), float(rows.min())]
    assert roll_from_level_line(pts) == pytest.approx(3.0, abs=0.4)
    # on screen the level line rises to the right (y decreases): the roll is positive
    assert pts[3] < pts[1]
    # a plumb line is the level line turned by 90 deg
    x1, y1, x2, y2 = pts
    mx, my = 0.5 * (x1 + x2), 0.5 * (y1 + y2)
    plumb = [mx - (y2 - my), my + (x2 - mx), mx + (y2 - my), my - (x2 - mx)]
    assert roll_from_plumb_line(plumb) == pytest.approx(roll_from_level_line(pts), abs=1e-9)
    assert roll_from_plumb_line([10, 100, 10, 0]) == 0.0
    with pytest.raises(InputError, match="--level-line"):
        roll_from_level_line([1, 1, 2, 2])


GOOD1 = {
    "format": "drumpiv-calibration-1",
    "drum_diameter_m": 0.28,
    "center_px": [640.0, 360.0],
    "radius_px": 330.0,
    "m_per_px": 0.28 / 660.0,
    "fps": 60.0,
    "image_width_px": 1280,
    "image_height_px": 720,
}


def test_calibration_keys_old_and_new(tmp_path):
    old = validate_calibration(GOOD1)  # format 1: no roll, a circle, detected
    assert old.roll_deg is None and old.drum.is_plain and old.geometry_source == "detected"
    new = validate_calibration(
        {
            **GOOD1,
            "format": "drumpiv-calibration-2",
            "roll_deg": -1.25,
            "roll_source": "level-line",
            "axis_ratio": 0.985,
            "ellipse_angle_deg": 12.0,
            "geometry_source": "given",
        }
    )
    d = new.drum
    assert (d.roll_deg, d.axis_ratio, d.ellipse_angle_deg) == (-1.25, 0.985, 12.0)
    back = read_calibration(write_calibration(tmp_path / "c.toml", new))
    assert back == new
    assert tomllib.loads((tmp_path / "c.toml").read_text())["roll_source"] == "level-line"
    for bad in (
        {"roll_deg": 60.0},
        {"axis_ratio": 1.2},
        {"geometry_source": "guess"},
        {"roll_source": "eye"},
    ):
        with pytest.raises(InputError, match=f"'{next(iter(bad))}'"):
            validate_calibration({**GOOD1, **bad})


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    frames = [
        np.clip(ring_drum(center=C, radius=R, seed=k, surface_deg=30.0 + k), 0, 255).astype(
            np.uint8
        )
        for k in range(3)
    ]
    return write_images(tmp_path_factory.mktemp("rim") / "imgs", frames)


def test_calibrate_detected_level_line_and_given(folder, tmp_path, capsys):
    out = tmp_path / "a.toml"
    base = ["calibrate", str(folder), "--drum-diameter", "0.28", "--fps", "50", "--out", str(out)]
    assert main(base) == 0
    text = capsys.readouterr().out
    assert text.count("assumed level") == 1  # said once
    cal = read_calibration(out)
    assert cal.roll_deg is None and cal.geometry_source == "detected"
    assert abs(cal.radius_px - R) < 0.3 and cal.axis_ratio == 1.0
    assert out.with_suffix(".png").stat().st_size > 20000
    # a level line: roll stored with its source, no "assumed level"
    assert main(base + ["--level-line", "100,300,500,279"]) == 0
    text = capsys.readouterr().out
    assert "assumed level" not in text and "a lens turns it" not in text
    cal = read_calibration(out)
    assert cal.roll_source == "level-line"
    assert cal.roll_deg == pytest.approx(math.degrees(math.atan2(21, 400)))
    # a level line in the frame's corner: a 1 % barrel would turn it by ~0.3 deg, said
    assert main(base + ["--level-line", "10,20,200,15"]) == 0
    assert "a lens turns it" in capsys.readouterr().out
    # ... and not when the lens's coefficient is given (the line is read through it)
    assert main(base + ["--level-line", "10,20,200,15", "--lens-k", "0"]) == 0
    assert "a lens turns it" not in capsys.readouterr().out
    # geometry by hand: no detection, written into the same file
    assert main(base + ["--center-px", "320,240", "--radius-px", "200", "--roll-deg", "-0.5"]) == 0
    cal = read_calibration(out)
    assert (cal.center_px, cal.radius_px, cal.geometry_source) == ((320.0, 240.0), 200.0, "given")
    assert (cal.roll_deg, cal.roll_source) == (-0.5, "given")
    assert 2 * cal.radius_px * cal.m_per_px == pytest.approx(0.28)
    # usage errors
    assert main(base + ["--center-px", "320,240"]) == 2
    assert main(base + ["--center-px", "320", "--radius-px", "200"]) == 2
    assert main(base + ["--roll-deg", "1", "--level-line", "0,0,100,0"]) == 2


def test_calibrate_refuses_an_ellipse_unless_told(tmp_path, capsys):
    frames = [
        np.clip(
            ring_drum(center=C, radius=R, axis_ratio=0.96, ellipse_angle_deg=10.0), 0, 255
        ).astype(np.uint8)
    ] * 2
    imgs = write_images(tmp_path / "e", frames)
    out = tmp_path / "e.toml"
    base = ["calibrate", str(imgs), "--drum-diameter", "0.28", "--fps", "50", "--out", str(out)]
    assert main(base) == 1 and not out.exists()
    assert "--max-ellipse" in capsys.readouterr().err
    # told to accept it: the 8-bit frames give the ellipse itself, not a circle near it
    assert main(base + ["--max-ellipse", "0.05"]) == 0
    cal = read_calibration(out)
    assert cal.axis_ratio == pytest.approx(0.96, abs=0.002)
    assert cal.radius_px == pytest.approx(R, rel=0.003)
    assert math.hypot(cal.center_px[0] - C[0], cal.center_px[1] - C[1]) < 0.003 * R


class _Src:
    def __init__(self, path, shape):
        self.path, self.shape = path, shape


def test_locate_drum_given_roll_and_warnings(tmp_path):
    from drumpiv.pipeline.locate import locate_drum
    from drumpiv.pipeline.settings import AnalyzeSettings

    src = _Src(tmp_path / "v.mp4", (720, 1280))
    s = AnalyzeSettings(
        grain_diameter_m=0.003,
        omega_rad_s=1.0,
        drum_diameter_m=0.28,
        center_px=(640.0, 360.0),
        radius_px=330.0,
    )
    loc = locate_drum(src, s)
    assert loc.source == "given" and loc.drum.radius_px == 330.0
    assert [w["code"] for w in loc.warnings] == ["level_unknown"]
    assert loc.warnings[0]["message"] == LEVEL_UNKNOWN
    s = AnalyzeSettings(
        grain_diameter_m=0.003,
        omega_rad_s=1.0,
        drum_diameter_m=0.28,
        center_px=(640.0, 360.0),
        radius_px=330.0,
        roll_deg=1.5,
    )
    loc = locate_drum(src, s)
    assert loc.warnings == () and loc.drum.roll_deg == 1.5
    # a calibration with a roll and an ellipse: no level warning, rim_ellipse above 1 %
    cal = validate_calibration({**GOOD1, "roll_deg": 0.7, "axis_ratio": 0.985})
    path = write_calibration(tmp_path / "c.toml", cal)
    s = AnalyzeSettings(grain_diameter_m=0.003, omega_rad_s=1.0, calibration=str(path))
    loc = locate_drum(src, s)
    assert [w["code"] for w in loc.warnings] == ["rim_ellipse"]
    assert loc.drum.roll_deg == 0.7 and loc.drum.axis_ratio == 0.985
    s = AnalyzeSettings(
        grain_diameter_m=0.003, omega_rad_s=1.0, calibration=str(path), roll_deg=-2.0
    )
    assert locate_drum(src, s).drum.roll_deg == -2.0  # analyze --roll-deg overrides


def test_analyze_geometry_options_are_checked(tmp_path):
    args = [
        "analyze",
        str(tmp_path / "v.mp4"),
        "--out",
        str(tmp_path / "o"),
        "--grain-diameter",
        "0.003",
        "--omega-rpm",
        "5",
    ]
    assert main(args + ["--center-px", "320,240", "--radius-px", "200"]) == 2  # no diameter
    assert main(args + ["--drum-diameter", "0.28", "--center-px", "320,240"]) == 2
    assert main(args + ["--drum-diameter", "0.28", "--roll-deg", "80"]) == 2


def _no_ring_720p(arc_deg, seed):
    """1280x720, no ring: the wall is seen only where the bed touches it, over ``arc_deg``."""
    center, radius = (640.2, 360.4), 345.5
    c = radius * math.cos(math.radians(arc_deg / 2))
    img = ring_drum((720, 1280), center, radius, style="none", fill_c_px=c, ss=2, seed=seed)
    return img, center, radius


@pytest.mark.parametrize("seed", [1, 3])
def test_no_ring_bed_arc_of_82_deg_pins_the_rim(seed):
    """82 deg of bed contact pin the centre: sigma ~0.11 px (0.03 % of R) from the fit."""
    img, center, radius = _no_ring_720p(82.0, seed)
    fit = find_rim(img)
    assert abs(fit.radius_px - radius) < 0.003 * radius, fit
    assert math.hypot(fit.center_px[0] - center[0], fit.center_px[1] - center[1]) < 0.003 * radius
    assert 70 < fit.arc_deg < 95
    assert fit.center_sigma_px < 0.001 * radius  # what the acceptance rests on


def test_no_ring_bed_arc_too_short_is_refused_naming_the_options():
    """70 deg of bed contact: the wall found is too short an arc to pin the centre (sigma
    several px, > 0.1 % of R), so the geometry must be given by hand."""
    img, _, _ = _no_ring_720p(70.0, 1)
    with pytest.raises(InputError, match=r"rim not pinned.*--center-px X,Y --radius-px R"):
        find_rim(img)


@pytest.mark.parametrize("seed", [0, 1])
def test_thin_dark_ring_on_light_housing_floor_not_clipped(seed):
    """A dark ring 5.4 px wide, blurred (sigma 1.5 px), on a light housing (640x360, R = 151 px):
    its floor covers less than 1 % of the frame, below the 1st percentile; clipped there, the
    halfway crossing moved 0.75 px inward (-0.73 % of R)."""
    center, radius = (322.87, 176.89), 151.2
    img = ring_drum(
        (360, 640), center, radius, style="dark", levels=(35.0, 8.0, 107.0), ring_px=5.4,
        blur_px=1.5, fill_c_px=-0.3 * radius, seed=seed,
    )  # fmt: skip
    fit = find_rim(img)
    assert abs(fit.radius_px - radius) < 0.003 * radius, fit
    assert math.hypot(fit.center_px[0] - center[0], fit.center_px[1] - center[1]) < 0.003 * radius


@pytest.mark.parametrize("seed", [0, 1])
def test_jpeg_ringing_in_front_of_the_wall_is_not_ribs(seed):
    """JPEG q 15 at 720p: its ringing leaves partial steps just inside and outside the wall,
    on different rays; taken for ribs' tips and base they moved the rim outward (+1.1..1.8 %).
    A step seen all round the empty arc is the wall."""
    center, radius = (640.3, 360.2), 302.4
    img = ring_drum(
        (720, 1280), center, radius, levels=(15.0, 199.0, 90.0), ring_px=26.0,
        fill_c_px=-0.3 * radius, blur_px=0.7, jpeg_quality=15, ss=2, seed=seed,
    )  # fmt: skip
    fit = find_rim(img)
    assert abs(fit.radius_px - radius) < 0.003 * radius, fit
    assert math.hypot(fit.center_px[0] - center[0], fit.center_px[1] - center[1]) < 0.003 * radius


@pytest.mark.xfail(
    strict=True,
    reason="find_rim on the mean image alone: turning ribs average into a half-level band "
    "R-h..R and the halfway crossing of the whole step lies mid-band (-h/2). The commands "
    "find the wall again on the extreme image, where the ribs vanish (wall_behind_ribs: "
    "test_ribs_turning_with_the_drum_hide_no_wall_on_the_extreme_image)",
)
@pytest.mark.parametrize("tooth_px", [2.16])
def test_turning_ribs_rim_at_their_base(tooth_px):
    """60 teeth 2.16 px high turning with the drum (labcam rim_ribs-1/-2: 1 mm at 720p, 2 mm at
    360p): the time average shows them as a band at the mean of wall and interior; the wall is
    its outer edge (the teeth's base). Measured: -0.9 % of R (the band's middle)."""
    center, radius = (322.87, 176.89), 151.2
    img = ring_drum(
        (360, 640), center, radius, levels=(15.0, 158.0, 91.0), ring_px=12.0, teeth=60,
        tooth_px=tooth_px, teeth_turning=True, blur_px=0.7, fill_c_px=-0.3 * radius,
    )  # fmt: skip
    fit = find_rim(img)
    assert abs(fit.radius_px - radius) < 0.003 * radius, fit


def test_ring_with_a_dark_moat_on_the_bed_side_is_not_an_ellipse(tmp_path):
    """A bright ring over the empty arc and a dark gap between the bed and the wall (grains
    keeping off it; drumpiv.synthetic.synth's 960x720 cw drum, H/R = 0.8): the ring is the wall. The
    bed-end search for ring-less drums followed the moat instead and made a round rim an
    ellipse (q = 0.975, centre 11 px off, profile 12.8 % of max|v|). The truth is where synth
    placed the drum."""
    from drumpiv.camera.video import mean_image, open_frames
    from drumpiv.synthetic.synth import SynthParams, write_synth_video
    from drumpiv.units import rpm_to_rad_s

    p = SynthParams(width_px=960, height_px=720, fps=60.0, duration_s=3.0, rotation="cw",
                    h_over_r=0.8, seed=7, omega_rad_s=rpm_to_rad_s(8), zs_over_h=0.5,
                    lambda_over_h=0.2)  # fmt: skip
    truth = write_synth_video(tmp_path / "v.mp4", p)
    fit = find_rim(mean_image(open_frames(tmp_path / "v.mp4")))
    (cx, cy), r = truth["center_px"], truth["radius_px"]
    assert fit.axis_ratio == 1.0
    assert math.hypot(fit.center_px[0] - cx, fit.center_px[1] - cy) < 0.003 * r
    assert abs(fit.radius_px - r) < 0.003 * r


@pytest.mark.parametrize("rib_height_m,backlit", [(0.001, False), (0.002, False), (0.002, True)])
def test_ribs_turning_with_the_drum_hide_no_wall_on_the_extreme_image(rib_height_m, backlit):
    """Issue #19 part 5: teeth on the wall blur into a ring of their own in the mean image,
    which puts the wall part way up them (-0.3 % of R for 1 mm, -0.6 % for 2 mm); on the
    per-pixel minimum their gaps have passed every pixel and the wall is at their base.
    Back-lit (the per-pixel maximum, dotted with the bed's dark grains) as well."""
    from drumpiv.camera.rim import detect_drum, wall_behind_ribs
    from drumpiv.synthetic.labcam import LabCamera, LabScene, lab_truth

    sc = LabScene(width_px=640, height_px=360, duration_s=2.0, rim="ribs",
                  rib_height_m=rib_height_m, seed=4, backlit=backlit)
    cam = LabCamera(sc)
    truth = lab_truth(sc, cam)
    frames = np.stack([cam.frame(0.08 * k, k).astype(np.float32) for k in range(25)])
    mean = frames.mean(axis=0)
    ext = {"min": frames.min(axis=0), "max": frames.max(axis=0)}
    plain = detect_drum(mean, drum_diameter_m=0.28)
    r_true = truth["radius_px"]
    assert plain.radius_px < r_true * (1 - 0.0015)  # the failure this fixes
    drum, found = wall_behind_ribs(plain, mean, ext, drum_diameter_m=0.28)
    assert found
    assert abs(drum.radius_px - r_true) < 0.001 * r_true
    assert math.dist(drum.center_px, truth["center_px"]) < 0.001 * r_true


def test_a_wall_without_ribs_is_left_as_the_mean_image_found_it():
    from drumpiv.camera.rim import detect_drum, wall_behind_ribs
    from drumpiv.synthetic.labcam import LabCamera, LabScene

    sc = LabScene(width_px=640, height_px=360, duration_s=2.0, rim="bright", seed=4)
    cam = LabCamera(sc)
    frames = np.stack([cam.frame(0.08 * k, k).astype(np.float32) for k in range(25)])
    mean = frames.mean(axis=0)
    plain = detect_drum(mean, drum_diameter_m=0.28)
    drum, found = wall_behind_ribs(plain, mean, {"min": frames.min(axis=0),
                                                 "max": frames.max(axis=0)},
                                   drum_diameter_m=0.28)
    assert not found and drum == plain
    assert wall_behind_ribs(plain, mean, None, drum_diameter_m=0.28) == (plain, False)


def test_glare_spots_by_the_wall_are_not_the_wall():
    """Two saturating glare spots just inside the wall over the empty arc, on a mid-grey
    interior about as bright as the bed (random scene 1103): the level classes take the spots'
    rays for the empty arc, and the spots' outer flanks (a slope as wide as the spot) lie
    within 3 % inside the wall there. Drawn here, apart from drumpiv: the wall is at R."""
    img = ring_drum(center=C, radius=R, style="bright", levels=(150.0, 230.0, 45.0),
                    ring_px=17.0)
    yy, xx = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    for u, deg, sig, amp in [(0.91, 78.0, 0.073, 260.0), (0.88, 35.0, 0.10, 150.0)]:
        x0 = C[0] + u * R * math.cos(math.radians(deg))
        y0 = C[1] - u * R * math.sin(math.radians(deg))
        img = img + amp * np.exp(-((xx - x0) ** 2 + (yy - y0) ** 2) / (2 * (sig * R) ** 2))
    rim = find_rim(np.clip(img, 0, 255))
    # before the sharpness test: radius -6.5 % (the flank at 0.97-0.99 R taken)
    assert rim.radius_px == pytest.approx(R, rel=0.003)
    assert math.hypot(rim.center_px[0] - C[0], rim.center_px[1] - C[1]) < 0.003 * R


def _pulled_bed(amplitude_px):
    """Grains ending 0 .. ``amplitude_px`` inside the wall, three times round the drum."""
    return lambda ang: amplitude_px * 0.5 * (1.0 + np.sin(3.0 * ang))


def test_short_arc_with_an_uneven_pull_warns_rim_uncertain():
    """No ring and an empty drum as dark as the background: the wall shows only where the bed
    ends, on 120 deg, pulled inward by 0 .. 0.6 px along the arc (drawn here, the wall at R).
    The centre moves by ~0.38 px (0.19 % of R) while the fit's own sigma says 0.06 px; the
    arc-section jackknife sees it (~0.59 px) and the warning names the arc and the options."""
    from drumpiv.camera.rim import RIM_UNCERTAIN, rim_uncertain_warning

    c = R * math.cos(math.radians(60.0))
    fit = find_rim(ring_drum(center=C, radius=R, style="none", fill_c_px=c,
                             bed_pull_px=_pulled_bed(0.6)))
    err = math.hypot(fit.center_px[0] - C[0], fit.center_px[1] - C[1])
    assert 110 < fit.arc_deg < 130
    assert err > 2 * fit.center_sigma_px  # the fit's sigma misses the shared pull
    assert fit.center_jackknife_px > max(err, RIM_UNCERTAIN * fit.radius_px)
    w = rim_uncertain_warning(fit.radius_px, fit.center_jackknife_px, fit.radius_jackknife_px,
                              fit.arc_deg)
    assert w is not None and w["code"] == "rim_uncertain"
    assert "arc of 1" in w["message"] and "--center-px X,Y --radius-px R" in w["message"]


def test_full_ring_with_the_same_pull_does_not_warn():
    """The same bed and pull inside a bright ring: the empty arc pins the rim (jackknife
    ~0.01 px, well under 0.1 % of R), no warning."""
    from drumpiv.camera.rim import rim_uncertain_warning

    c = R * math.cos(math.radians(60.0))
    fit = find_rim(ring_drum(center=C, radius=R, style="bright", fill_c_px=c,
                             bed_pull_px=_pulled_bed(0.6)))
    assert math.hypot(fit.center_px[0] - C[0], fit.center_px[1] - C[1]) < 0.05
    assert max(fit.center_jackknife_px, fit.radius_jackknife_px) < 0.05
    assert rim_uncertain_warning(fit.radius_px, fit.center_jackknife_px,
                                 fit.radius_jackknife_px, fit.arc_deg) is None


def test_jackknife_kept_in_the_calibration_and_warned(tmp_path):
    """The rim's arc and jackknife go into cal.toml and back; calibrate warns from them."""
    from drumpiv.pipeline.calibrate import calibration_warnings

    cal = validate_calibration({**GOOD1, "rim_arc_deg": 120.0, "center_jackknife_px": 0.6,
                                "radius_jackknife_px": 0.7})
    back = read_calibration(write_calibration(tmp_path / "c.toml", cal))
    assert back == cal
    codes = [w["code"] for w in calibration_warnings(back)]
    assert "rim_uncertain" in codes
    pinned = validate_calibration({**GOOD1, "center_jackknife_px": 0.01,
                                   "radius_jackknife_px": 0.01})
    assert "rim_uncertain" not in [w["code"] for w in calibration_warnings(pinned)]
    with pytest.raises(InputError, match="'center_jackknife_px'"):
        validate_calibration({**GOOD1, "center_jackknife_px": -1.0})

"""Test helpers: lab-like synthetic drum frames, videos and image folders, and a truncated mp4.

The frame generator is deliberately small and independent from ``drumpiv.synthetic.synth`` so that
the
geometry tests check the detectors against a truth built here, not by the code under test.
"""

from __future__ import annotations

import struct
from pathlib import Path

import cv2
import numpy as np


def drum_frame(
    shape=(240, 320),
    center=(161.3, 118.7),
    radius=101.4,
    *,
    theta_deg=30.0,
    rises_to_the_right=True,
    c_px=20.0,
    grain_px=9.0,
    rim="lit",
    rim_px=6.0,
    noise=4.0,
    blur=1.0,
    lone_grains=3,
    bit_depth=8,
    seed=0,
    with_drum=True,
):
    """A grey frame of a drum: background, rim, dark empty drum, a bed of shaded grains.

    The bed lies below the line at signed distance ``c_px`` from the centre (``c > 0``: below
    half full) inclined by ``theta_deg``; the top row of grains is tangent to that line.
    Returns a uint8 or uint16 array (values scaled to the bit depth).
    """
    rng = np.random.default_rng(seed)
    h, w = shape
    cx, cy = center
    img = np.full(shape, 70.0 if rim == "dark" else 25.0)
    yy, xx = np.mgrid[0:h, 0:w]
    rr = np.hypot(xx - cx, yy - cy)
    if with_drum:
        img[rr < radius + rim_px] = 230.0 if rim == "lit" else 3.0
        img[rr < radius] = 18.0
        th = np.deg2rad(theta_deg)
        # Drum frame: X right, Y up; the surface rises to the right: direction (cos, sin).
        t = np.array([np.cos(th), np.sin(th) if rises_to_the_right else -np.sin(th)])
        n_up = np.array([-t[1], t[0]])  # normal pointing up, out of the bed
        # surface line: points p with n_up . p = -c (c > 0: the line lies below the centre)
        r_g = grain_px / 2
        canvas = np.zeros(shape, np.float32)
        pitch_u = grain_px * 1.02
        pitch_v = grain_px * 0.9
        n_rows = int(2 * radius / pitch_v) + 2
        n_cols = int(2 * radius / pitch_u) + 3
        for i in range(n_rows):
            depth = r_g + i * pitch_v  # below the line, along -n_up
            off = (i % 2) * pitch_u / 2
            for j in range(-n_cols, n_cols + 1):
                u = j * pitch_u + off + rng.uniform(-0.08, 0.08) * grain_px
                d = depth + (rng.uniform(0, 0.08) * grain_px if i else 0.0)
                p = u * t + (-c_px - d) * n_up
                if np.hypot(*p) > radius - 0.3 * r_g:  # wall grains touch the rim
                    continue
                x = cx + p[0]
                y = cy - p[1]
                _shaded_disk(canvas, x, y, r_g * rng.uniform(0.92, 1.0), rng.uniform(150, 210))
        for _ in range(lone_grains):
            # a few grains bouncing above the surface, well inside the drum
            u = rng.uniform(-0.3, 0.3) * radius
            p = u * t + (-c_px + rng.uniform(2.0, 4.0) * grain_px) * n_up
            if np.hypot(*p) < radius - grain_px:
                _shaded_disk(canvas, cx + p[0], cy - p[1], r_g, 190.0)
        inside = rr < radius
        img[inside] = np.maximum(img[inside], canvas[inside])
    if blur:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    img = img + rng.normal(0.0, noise, shape)
    if bit_depth == 16:
        return np.clip(img * 257.0, 0, 65535).astype(np.uint16)
    return np.clip(img, 0, 255).astype(np.uint8)


def _shaded_disk(canvas, x, y, r, peak):
    """A lit sphere seen from the front: bright cap, darker edge (in place)."""
    h, w = canvas.shape
    x0, x1 = max(int(x - r - 1), 0), min(int(x + r + 2), w)
    y0, y1 = max(int(y - r - 1), 0), min(int(y + r + 2), h)
    if x1 <= x0 or y1 <= y0:
        return
    yy, xx = np.mgrid[y0:y1, x0:x1]
    q = ((xx - x) ** 2 + (yy - y) ** 2) / (r * r)
    val = np.where(q < 1.0, peak * (0.55 + 0.45 * np.sqrt(np.clip(1.0 - q, 0, 1))), 0.0)
    np.maximum(canvas[y0:y1, x0:x1], val, out=canvas[y0:y1, x0:x1])


def _specular_disk(canvas, x, y, r, peak, rng):
    """A glass bead under a front light: a body at 20 % of ``peak``, a highlight of ~r/4."""
    h, w = canvas.shape
    x0, x1 = max(int(x - r - 1), 0), min(int(x + r + 2), w)
    y0, y1 = max(int(y - r - 1), 0), min(int(y + r + 2), h)
    if x1 <= x0 or y1 <= y0:
        return
    yy, xx = np.mgrid[y0:y1, x0:x1]
    q = ((xx - x) ** 2 + (yy - y) ** 2) / (r * r)
    hx, hy = x + rng.uniform(-0.4, 0.0) * r, y + rng.uniform(-0.4, 0.0) * r
    spot = np.exp(-((xx - hx) ** 2 + (yy - hy) ** 2) / (2 * (0.22 * r) ** 2))
    val = np.where(q < 1.0, peak * (0.2 + 0.8 * spot), 0.0)
    np.maximum(canvas[y0:y1, x0:x1], val, out=canvas[y0:y1, x0:x1])


def write_video(path, frames, fps=30.0, fourcc="mp4v"):
    """Write grey uint8 frames with cv2.VideoWriter; returns the path."""
    frames = list(frames)
    h, w = frames[0].shape
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h), isColor=False)
    assert wr.isOpened(), f"cannot write {path} with {fourcc}"
    for f in frames:
        wr.write(f)
    wr.release()
    return Path(path)


def write_images(folder, frames, ext=".png", name="frame"):
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(frames):
        assert cv2.imwrite(str(folder / f"{name}{i}{ext}"), f)
    return folder


# -- MP4 surgery: a truncated recording that still opens -----------------------------------
def _boxes(b, start=0, end=None):
    end = len(b) if end is None else end
    i = start
    while i < end:
        size, typ = struct.unpack(">I4s", b[i : i + 8])
        hdr = 8
        if size == 1:
            size = struct.unpack(">Q", b[i + 8 : i + 16])[0]
            hdr = 16
        if size == 0:
            size = end - i
        yield typ.decode("latin1"), i, size, hdr
        i += size


def faststart(data: bytes) -> bytes:
    """Move the ``moov`` index of an MP4 before ``mdat`` (as cameras and ``-movflags
    faststart`` do), shifting the chunk offsets; a cut-off copy of the result still opens."""
    top = list(_boxes(data))
    moov = next(t for t in top if t[0] == "moov")
    mv = bytearray(data[moov[1] : moov[1] + moov[2]])
    shift = len(mv)

    def patch(buf, s, e):
        for typ, i, size, hdr in _boxes(buf, s, e):
            if typ in ("trak", "mdia", "minf", "stbl"):
                patch(buf, i + hdr, i + size)
            elif typ == "stco":
                n = struct.unpack(">I", buf[i + 12 : i + 16])[0]
                for k in range(n):
                    o = i + 16 + 4 * k
                    v = struct.unpack(">I", buf[o : o + 4])[0]
                    buf[o : o + 4] = struct.pack(">I", v + shift)

    patch(mv, 8, len(mv))
    out = bytearray()
    for typ, i, size, _ in top:
        if typ == "moov":
            continue
        out += data[i : i + size]
        if typ == "ftyp":
            out += mv
    return bytes(out)


def truncated_mp4(path, frames, keep=0.5, fps=30.0):
    """An mp4 written by cv2.VideoWriter, index moved first, then cut to ``keep`` of its bytes."""
    full = write_video(Path(path).with_suffix(".full.mp4"), frames, fps=fps)
    data = faststart(full.read_bytes())
    Path(path).write_bytes(data[: int(len(data) * keep)])
    full.unlink()
    return Path(path)


# -- scenes for the surface detector: any polarity, roll, curved surfaces, no rim ------------
class SurfaceScene:
    """The drawn truth of :func:`surface_scene`: the interface as a curve in the gravity frame.

    The interface is ``h(s) = height(s)`` above the reference line, ``s`` along it; the
    reference line is at signed distance ``c_px`` below the drum centre, inclined by
    ``theta_deg`` to the true horizontal. All lengths in pixels of the drum frame (X along the
    true horizontal, Y up), origin at the drum centre.
    """

    def __init__(self, radius, theta_deg, rises_to_the_right, c_px, height):
        th = np.deg2rad(theta_deg)
        self.radius = radius
        self.t = np.array([np.cos(th), np.sin(th) if rises_to_the_right else -np.sin(th)])
        self.n = np.array([-self.t[1], self.t[0]])  # up, out of the bed
        self.c_px = c_px
        self.height = height

    def point(self, s):
        """Drum-frame point of the interface at ``s``."""
        s = np.asarray(s, dtype=float)
        h = self.height(s)
        return (s[..., None] * self.t + (h - self.c_px)[..., None] * self.n).T

    def sigma_truth(self, theta_deg, rises_to_the_right, window_px):
        """Height above the wall and local angle of the interface on Sigma's axis.

        Sigma's axis is the perpendicular from the centre to a chord line of angle
        ``theta_deg`` (the detected one: Sigma is defined by it). ``H`` is where that axis
        meets the drawn curve (bisection), the local angle the least-squares line of the
        curve's points within ``window_px`` of the axis, measured along the chord.
        """
        th = np.deg2rad(theta_deg)
        e = np.array([np.cos(th), np.sin(th) if rises_to_the_right else -np.sin(th)])
        nz = np.array([-e[1], e[0]])
        s = np.linspace(-self.radius, self.radius, 20001)
        P = self.point(s)
        along = e @ P  # position along the chord
        i = int(np.argmin(np.abs(along)))
        # refine by linear interpolation between the neighbouring samples
        j = i + 1 if along[i] * along[min(i + 1, len(s) - 1)] <= 0 else i - 1
        w = along[i] / (along[i] - along[j])
        Pz = (1 - w) * P[:, i] + w * P[:, j]
        H = float(nz @ Pz + self.radius)
        near = np.abs(along) <= window_px
        b = np.polyfit(along[near], nz @ P[:, near], 1)[0]
        d = e + b * nz
        return H, float(np.degrees(np.arctan2(abs(d[1]), abs(d[0]))))


def surface_scene(
    shape=(400, 400),
    center=(200.3, 199.6),
    radius=186.0,
    *,
    theta_deg=30.0,
    rises_to_the_right=True,
    c_px=20.0,
    height=None,
    grain_px=8.0,
    bed="bright",
    rim="lit",
    rim_px=6.0,
    background=None,
    roll_deg=0.0,
    axis_ratio=1.0,
    gradient=0.0,
    glare=0.0,
    noise=3.0,
    blur=0.8,
    grain_style="shaded",
    seed=0,
):
    """A drum frame drawn from a known interface curve; returns ``(uint8 frame, SurfaceScene)``.

    Independent from the detector and from ``drumpiv.synthetic.synth``: grains are shaded disks, a
    top
    layer of grains tangent to the interface from below (spaced one diameter along it) on a
    jittered lattice that fills the bed underneath.

    Parameters
    ----------
    height : callable, optional
        ``h(s)``, interface height above the reference line (pixels) at ``s`` along it;
        default 0 (a straight surface).
    bed : {"bright", "dark"}
        Lit grains on a dark drum, or dark grains (back-lit silhouettes) on a bright drum.
    rim : {"lit", "dark", "none"}
        Rim ring style; ``"none"`` draws no rim at all.
    background : float, optional
        Grey level outside the drum; default that of the empty drum (no visible drum edge).
    roll_deg : float
        Camera roll: the true horizontal appears turned counter-clockwise by this angle.
    axis_ratio : float
        A camera tilted about the image's x axis foreshortens y by this factor: the rim is an
        ellipse with its major axis along x (grains stay drawn as discs).
    gradient, glare : float
        Multiplicative illumination ramp across the frame (0.3 = +-30 %) and the peak of a
        glare spot on the glass over the empty part of the drum (grey levels).
    grain_style : {"shaded", "specular"}
        Matte spheres (bright cap, darker edge), or glass beads under a front light: a dim body
        and one small bright highlight each (the bed is a field of bright dots).
    """
    rng = np.random.default_rng(seed)
    h_img, w_img = shape
    cx, cy = center
    height = height if height is not None else (lambda s: np.zeros_like(np.asarray(s, float)))
    scene = SurfaceScene(radius, theta_deg, rises_to_the_right, c_px, height)
    empty, grain_lo, grain_hi = (15.0, 150.0, 215.0) if bed == "bright" else (225.0, 20.0, 70.0)
    bg = empty if background is None else background
    r = np.deg2rad(roll_deg)
    rot = np.array([[np.cos(r), -np.sin(r)], [np.sin(r), np.cos(r)]])  # drum -> screen (y up)
    rot = np.diag([1.0, axis_ratio]) @ rot  # then the foreshortening of a tilted camera

    def to_img(P):
        q = rot @ P
        return cx + q[0], cy - q[1]

    yy, xx = np.mgrid[0:h_img, 0:w_img].astype(float)
    rr = np.hypot(xx - cx, (yy - cy) / axis_ratio)  # the rim: a circle in the drum's plane
    img = np.full(shape, bg, dtype=np.float64)
    if rim != "none":
        img[rr < radius + rim_px] = 235.0 if rim == "lit" else 5.0
    img[rr < radius] = empty
    # grains: a top layer along the curve, then a lattice below it
    r_g = grain_px / 2.0
    centres = []
    s_top = np.arange(-radius, radius, grain_px * 1.01) + rng.uniform(0, grain_px)
    P = scene.point(s_top)
    # the normal of the curve, for the tangent top layer
    ds = 1e-3
    dP = (scene.point(s_top + ds) - scene.point(s_top - ds)) / (2 * ds)
    nrm = np.stack([-dP[1], dP[0]]) / np.hypot(dP[0], dP[1])
    centres += list((P - r_g * nrm).T)
    pitch = grain_px * 1.02
    for i in range(1, int(2 * radius / (0.9 * grain_px)) + 2):
        off = (i % 2) * pitch / 2
        s = np.arange(-radius - off, radius, pitch) + rng.uniform(-0.08, 0.08, 1) * grain_px
        depth = r_g + i * 0.9 * grain_px + rng.uniform(0, 0.08) * grain_px
        # depth below the curve, measured along the reference normal
        Q = s[None, :] * scene.t[:, None] + (height(s) - c_px - depth)[None, :] * scene.n[:, None]
        centres += list(Q.T)
    canvas = np.zeros(shape, np.float32)
    for p in centres:
        if np.hypot(*p) > radius - 0.3 * r_g:
            continue
        x, y = to_img(p)
        peak = rng.uniform(grain_lo, grain_hi)
        if grain_style == "specular":
            _specular_disk(canvas, x, y, r_g * rng.uniform(0.92, 1.0), peak, rng)
        else:
            _shaded_disk(canvas, x, y, r_g * rng.uniform(0.92, 1.0), peak)
    inside = rr < radius
    hit = canvas > 0
    if bed == "bright":
        img[inside] = np.maximum(img[inside], canvas[inside])
    else:  # silhouettes: darkest at the grain's middle, the light through the gaps
        sil = np.where(hit, 0.6 * canvas, empty)  # shaded disks -> dark discs
        img[inside & hit] = sil[inside & hit]
    if glare:
        gx, gy = to_img(np.array([0.3 * radius, 0.55 * radius]))
        img += glare * np.exp(-((xx - gx) ** 2 + (yy - gy) ** 2) / (2 * (0.12 * radius) ** 2))
    if gradient:
        img *= 1.0 + gradient * (xx - cx) / (w_img / 2.0)
    if blur:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    img = img + rng.normal(0.0, noise, shape)
    return np.clip(img, 0, 255).astype(np.uint8), scene


# -- rims of every style, drawn with exact sub-pixel edges ----------------------------------
def ring_drum(
    shape=(480, 640),
    center=(321.37, 238.81),
    radius=201.3,
    *,
    style="bright",
    ring_px=20.0,
    fill_c_px=10.0,
    surface_deg=32.0,
    teeth=0,
    tooth_px=3.0,
    teeth_turning=False,
    frame=False,
    gradient=0.0,
    glare=False,
    roll_deg=0.0,
    axis_ratio=1.0,
    ellipse_angle_deg=0.0,
    layers_px=0.0,
    noise=1.0,
    levels=None,
    blur_px=0.0,
    jpeg_quality=0,
    bed_pull_px=None,
    ss=4,
    seed=0,
):
    """A time-averaged drum image whose inner-wall step edge lies exactly at ``radius``.

    Drawn on a grid ``ss`` times finer and area-averaged, so the edge is exact to sub-pixel
    precision (pixel centres at integer coordinates). Independent of drumpiv's renderers.

    ``style``: ``"bright"`` (a lit ring ``ring_px`` wide outside the wall), ``"dark"`` (a dark
    ring over a dark empty drum), ``"none"`` (no ring: outside the wall is the background, as
    dark as the empty drum). ``teeth`` > 0 raises that many ribs ``tooth_px`` high on the inner
    wall (the wall radius is at their base; ``teeth_turning``: turning with the drum, the time
    average shows them as a band ``tooth_px`` wide at the mean of wall and interior, the teeth
    being half the pitch wide). ``frame`` adds the drum's square frame and bolts
    outside the ring; ``gradient`` a left-right lighting slope plus vignetting; ``glare`` a
    bright spot on the glass over the empty part. The bed (grains touching the wall, blurred as
    by a time average; ``layers_px`` > 0 adds the concentric grain layers along the wall) lies
    below a line at signed distance ``fill_c_px`` from the centre, rising at ``surface_deg``.
    ``roll_deg`` turns the whole scene (gravity) counter-clockwise on screen;
    ``axis_ratio``/``ellipse_angle_deg`` foreshorten it (a tilted camera, see
    drumpiv.camera.drum_frame.DrumFrame). ``levels`` = (empty drum, ring, background) replaces the
    style's grey levels; ``blur_px`` blurs the drawing (optics, Gaussian sigma in px) and
    ``jpeg_quality`` > 0 passes it through a JPEG coder at that quality (MJPEG's ringing and
    8x8 blocks along the edges). ``bed_pull_px``, a function of the scene angle (radians,
    counter-clockwise from +X), ends the bed that many px inside the wall (grains pulling the
    wall's edge inward, unevenly along the arc); the gap shows the empty drum.
    Returns float32 grey levels 0..255.
    """
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(seed)
    h, w = shape
    cx, cy = center
    off = (np.arange(ss) + 0.5) / ss - 0.5
    ys = (np.arange(h)[:, None] + off[None, :]).ravel()
    xs = (np.arange(w)[:, None] + off[None, :]).ravel()
    dx = (xs[None, :] - cx).astype(np.float32)
    dy = (ys[:, None] - cy).astype(np.float32)
    # image offsets -> scene coordinates (Y up): undo foreshortening, then the roll
    phi = np.deg2rad(ellipse_angle_deg)
    u1 = dx * np.cos(phi) - dy * np.sin(phi)  # along the major axis (screen y up = -dy)
    u2 = dx * np.sin(phi) + dy * np.cos(phi)  # minus the minor-axis component
    u2 = u2 / axis_ratio
    sx = u1 * np.cos(phi) + u2 * np.sin(phi)
    sy_up = u1 * np.sin(phi) - u2 * np.cos(phi)
    r_ = np.deg2rad(roll_deg)
    X = sx * np.cos(r_) + sy_up * np.sin(r_)
    Y = -sx * np.sin(r_) + sy_up * np.cos(r_)
    rr = np.hypot(X, Y)
    ang = np.arctan2(Y, X)
    levels_by_style = {
        "bright": (25.0, 110.0, 45.0),
        "dark": (22.0, 6.0, 70.0),
        "none": (15.0, 15.0, 15.0),
    }
    empty, ring, bg = levels_by_style[style] if levels is None else levels
    img = np.full(rr.shape, bg, np.float32)
    if frame:
        half = radius + ring_px + 0.12 * radius
        sq = (np.abs(X) < half) & (np.abs(Y) < half)
        img[sq & (rr > radius + ring_px + 0.05 * radius)] = 150.0
        for k in range(8):
            a = 2 * np.pi * k / 8 + 0.3
            bx, by = (
                (radius + ring_px + 0.085 * radius) * np.cos(a),
                (radius + ring_px + 0.085 * radius) * np.sin(a),
            )
            img[np.hypot(X - bx, Y - by) < 0.02 * radius] = 235.0
    wall = radius
    if teeth and not teeth_turning:
        # ribs: a square wave in angle, half the pitch wide
        on = (np.floor(ang / (2 * np.pi) * teeth * 2) % 2) == 0
        wall = np.where(on, radius - tooth_px, radius)
    img[rr < radius + ring_px] = ring
    inside = rr < wall
    img[inside] = empty
    if teeth and teeth_turning:
        img[inside & (rr >= radius - tooth_px)] = 0.5 * (empty + ring)
    # the bed: below the line n.p = -c, n the upward normal of a line rising at surface_deg
    t = np.deg2rad(surface_deg)
    n_up = (-np.sin(t), np.cos(t))
    bed = inside & (X * n_up[0] + Y * n_up[1] < -fill_c_px)
    if bed_pull_px is not None:
        bed &= rr < radius - bed_pull_px(ang)
    tex = gaussian_filter(rng.normal(0, 1, (h, w)).astype(np.float32), 3.0)
    tex = np.repeat(np.repeat(tex / (tex.std() + 1e-9), ss, 0), ss, 1)
    grain = 165.0 + 20.0 * tex
    if layers_px:
        grain = grain + 30.0 * np.cos(2 * np.pi * (radius - rr) / layers_px) * (
            rr > radius - 3 * layers_px
        )
    img[bed] = grain[bed]
    if glare:
        gx, gy = -0.25 * radius, 0.55 * radius
        img += 120.0 * np.exp(-((X - gx) ** 2 + (Y - gy) ** 2) / (2 * (0.08 * radius) ** 2))
    if gradient:
        img *= 1.0 + gradient * (dx / w) - gradient * ((dx**2 + dy**2) / (w * w))
    img = img.reshape(h, ss, w, ss).mean(axis=(1, 3))
    if blur_px:
        img = gaussian_filter(img, blur_px)
    img = img + rng.normal(0.0, noise, img.shape)
    img = np.clip(img, 0, 255).astype(np.float32)
    if jpeg_quality:
        import cv2

        ok, buf = cv2.imencode(
            ".jpg", img.astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality]
        )
        img = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE).astype(np.float32)
    return img

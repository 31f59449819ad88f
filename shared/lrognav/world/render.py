"""Offscreen RGB, depth and ground-truth segmentation of a House with MuJoCo.

Consumes a :class:`~lrognav.world.house.House` and camera poses ``(x_m, y_m, yaw_rad)`` in the
world frame (x east, y north, z up; yaw counter-clockwise from +x); produces
:class:`RenderedFrame` objects: ``rgb`` (H, W, 3) uint8, ``depth_m`` (H, W) float32 and
``labels`` (H, W) uint8.

Camera: pinhole at ``(x_m, y_m, camera_height_m)``, optical axis horizontal along the yaw, image
``width`` x ``height`` with square pixels and horizontal field of view ``hfov_deg`` (MuJoCo wants
the vertical one; :func:`lrognav.world.scene.vertical_fov_deg` converts). Row 0 is the top of the
image, column 0 its left; see :attr:`Renderer.intrinsics` for the pixel <-> ray rule.

Depth convention (lrog_spec 2.2 describes Habitat's sensor as SemExp consumes it):
``depth_m`` is metric depth **along the optical axis** (the z of the camera frame, not the ray
length), in metres, with **0 meaning "no reading"**: nothing was hit, the surface is nearer than
``depth_min_m`` or farther than ``depth_max_m``, or the noise model dropped the pixel. Habitat's
normalised sensor instead clips to ``[min, max]`` and rescales to [0, 1], so a too-near pixel
reads 0 and a too-far one reads 1; :func:`habitat_normalized_depth` produces that form from ours
(every "no reading" becomes 1, which SemExp's ``> 0.99 -> invalid`` rule discards; Habitat
itself would give 0 for the too-near case, which SemExp fills with the column's maximum).
SemExp then converts with ``depth_cm = 50 + 500 * d`` (not ``50 + 450 * d``; see the spec).

Appearance (``appearance``, ``appearance_seed``; :mod:`lrognav.world.appearance`): materials and
lights, ``random`` per house and instance by default, ``category`` for the fixed look of
earlier versions; object shapes (``object_shapes``; :mod:`lrognav.world.shapes`): ``parts``
(chairs with legs and backs, ...) by default, ``prisms`` for full boxes. Neither changes what
a frame is made of, and the appearance changes only ``rgb``.

Labels: ``LABEL_NONE`` (0) for floor, walls, fixtures, supports and sky, ``LABEL_OFFSET + object
index`` for object instances (:mod:`lrognav.categories`), from MuJoCo's segmentation rendering
(segment id -> geom id -> label lookup table) rather than from the RGB colours.

Speed: shadows, multisampling, reflections, haze and fog are off; colour and depth come from one
pass; labels from a second pass that draws only the object geoms and keeps a label where that
pass's depth equals the first's (the object is what the camera sees there); the GL context,
scenes and buffers are reused between frames.
MuJoCo picks its GL backend from ``MUJOCO_GL`` when it is first imported: set ``MUJOCO_GL=egl``
(or ``osmesa``) on machines without a display.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from types import TracebackType

import numpy as np

from lrognav.categories import GIBSON_OBJECTS, LABEL_NONE, LABEL_OFFSET, LABEL_OTHER
from lrognav.errors import LrognavError
from lrognav.mapping.projection import PinholeIntrinsics
from lrognav.world.appearance import DEFAULT_APPEARANCE
from lrognav.world.house import House
from lrognav.world.scene import (
    SCENERY_GROUP,
    CameraSpec,
    SceneDescription,
    build_scene,
    vertical_fov_deg,
)
from lrognav.world.shapes import DEFAULT_OBJECT_SHAPES


class RenderError(LrognavError, RuntimeError):
    """The renderer could not be set up (no GL backend, image larger than allowed, ...)."""


@dataclass(frozen=True)
class DepthNoise:
    """Depth sensor noise, applied to surfaces hit before the range check.

    ``d' = d * (1 + N(0, multiplicative_std)) + N(0, additive_std_m)``, then pixels outside
    ``[depth_min_m, depth_max_m]`` read 0, then each pixel drops to 0 with ``dropout_prob``.
    The generator is seeded once per renderer, so a sequence of frames is reproducible.
    """

    multiplicative_std: float = 0.0
    additive_std_m: float = 0.0
    dropout_prob: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.multiplicative_std < 0 or self.additive_std_m < 0:
            raise ValueError("depth noise standard deviations must be >= 0")
        if not 0.0 <= self.dropout_prob <= 1.0:
            raise ValueError(f"dropout_prob must be in [0, 1], got {self.dropout_prob}")


@dataclass(frozen=True)
class RenderedFrame:
    """One camera frame. ``depth_m``: metres along the optical axis, 0 = no reading."""

    rgb: np.ndarray  # (H, W, 3) uint8
    depth_m: np.ndarray  # (H, W) float32
    labels: np.ndarray  # (H, W) uint8


def habitat_normalized_depth(
    depth_m: np.ndarray, depth_min_m: float = 0.5, depth_max_m: float = 5.0
) -> np.ndarray:
    """Habitat's normalised depth in [0, 1] (float32) from our metric depth.

    Valid pixels map to ``(d - min) / (max - min)``; "no reading" (0) maps to 1.0, which SemExp
    treats as out of range (``> 0.99``). Returns (H, W); SemExp adds a trailing channel axis.
    """
    if depth_max_m <= depth_min_m:
        raise ValueError(f"depth range [{depth_min_m}, {depth_max_m}] m is empty")
    d = np.asarray(depth_m, np.float32)
    out = np.clip((d - depth_min_m) / (depth_max_m - depth_min_m), 0.0, 1.0)
    out[d <= 0.0] = 1.0
    return out.astype(np.float32, copy=False)


def metric_depth_from_habitat(
    normalized: np.ndarray, depth_min_m: float = 0.5, depth_max_m: float = 5.0
) -> np.ndarray:
    """Inverse of :func:`habitat_normalized_depth`: metres, 0 where the value is 0 or >= 1."""
    n = np.asarray(normalized, np.float32)
    out = depth_min_m + n * (depth_max_m - depth_min_m)
    out[(n <= 0.0) | (n >= 1.0)] = 0.0
    return out.astype(np.float32, copy=False)


# ---- pictures --------------------------------------------------------------------------------
# A perceptual ramp (dark blue -> cyan -> yellow -> red, close to "turbo") for depth pictures.
_DEPTH_RAMP = np.array(
    [
        [48, 18, 59],
        [70, 107, 227],
        [40, 188, 235],
        [50, 242, 152],
        [164, 252, 60],
        [237, 208, 58],
        [251, 128, 34],
        [210, 48, 5],
        [122, 4, 3],
    ],
    np.float32,
)


def depth_to_rgb(depth_m: np.ndarray, depth_max_m: float = 5.0) -> np.ndarray:
    """(H, W, 3) uint8 picture of a depth image: near blue, far red, "no reading" black."""
    d = np.asarray(depth_m, np.float32)
    t = np.clip(d / depth_max_m, 0.0, 1.0) * (len(_DEPTH_RAMP) - 1)
    i = np.minimum(t.astype(np.int32), len(_DEPTH_RAMP) - 2)
    frac = (t - i)[..., None]
    rgb = _DEPTH_RAMP[i] * (1.0 - frac) + _DEPTH_RAMP[i + 1] * frac
    rgb[d <= 0] = 0.0
    return rgb.astype(np.uint8)


def labels_to_rgb(labels: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 picture of a label image in the palette of ``lrognav.world.draw``."""
    from lrognav.world.draw import OBJECT_RGB

    palette = np.zeros((256, 3), np.uint8)
    palette[LABEL_NONE] = (40, 40, 40)
    for k, name in enumerate(GIBSON_OBJECTS):
        palette[LABEL_OFFSET + k] = OBJECT_RGB[name]
    palette[LABEL_OTHER] = (255, 255, 255)
    return palette[np.asarray(labels, np.uint8)]


def frame_mosaic(frame: RenderedFrame, depth_max_m: float = 5.0) -> np.ndarray:
    """RGB, depth and labels side by side, (H, 3W, 3) uint8."""
    return np.concatenate(
        [frame.rgb, depth_to_rgb(frame.depth_m, depth_max_m), labels_to_rgb(frame.labels)],
        axis=1,
    )


def _background(height: int, width: int) -> np.ndarray:
    """Ceiling-white sky, a little darker towards the top: the house has no ceiling."""
    t = np.linspace(0.0, 1.0, height, dtype=np.float32)[:, None]
    top = np.array([0.80, 0.80, 0.81], np.float32)
    horizon = np.array([0.93, 0.93, 0.92], np.float32)
    rows = (255.0 * (top + (horizon - top) * t)).astype(np.uint8)
    return np.ascontiguousarray(np.broadcast_to(rows[:, None, :], (height, width, 3)))


def _import_mujoco():
    try:
        import mujoco
    except ImportError as exc:
        raise RenderError(
            "rendering needs the 'mujoco' package: pip install 'lrognav[sim]'"
        ) from exc
    # MuJoCo loads the MUJOCO_GL backend on import: a bad value raises RuntimeError, a backend
    # whose system library is missing (osmesa without libOSMesa) AttributeError or OSError.
    except (RuntimeError, AttributeError, OSError) as exc:
        backend = os.environ.get("MUJOCO_GL", "<unset>")
        raise RenderError(
            f"MuJoCo could not load its GL backend (MUJOCO_GL={backend}): "
            f"{type(exc).__name__}: {exc}; set MUJOCO_GL=egl (or osmesa with libOSMesa installed)"
        ) from exc
    return mujoco


class Renderer:
    """Offscreen renderer of one house; reuse it for every frame of an episode.

    Use as a context manager or call :meth:`close`; one instance per thread (OpenGL contexts are
    bound to threads).
    """

    def __init__(
        self,
        house: House,
        width: int = 640,
        height: int = 480,
        hfov_deg: float = 79.0,
        camera_height_m: float = 0.88,
        depth_min_m: float = 0.5,
        depth_max_m: float = 5.0,
        depth_noise: DepthNoise | None = None,
        near_clip_m: float = 0.05,
        appearance: str = DEFAULT_APPEARANCE,
        appearance_seed: int = 0,
        object_shapes: str = DEFAULT_OBJECT_SHAPES,
    ) -> None:
        if width <= 0 or height <= 0:
            raise ValueError(f"image size must be positive, got {width}x{height}")
        if not 0.0 <= depth_min_m < depth_max_m:
            raise ValueError(f"depth range [{depth_min_m}, {depth_max_m}] m is empty")
        if near_clip_m > depth_min_m:
            raise ValueError(f"near_clip_m {near_clip_m} must not exceed depth_min_m {depth_min_m}")
        self.house = house
        self.width = int(width)
        self.height = int(height)
        self.hfov_deg = float(hfov_deg)
        self.camera_height_m = float(camera_height_m)
        self.depth_min_m = float(depth_min_m)
        self.depth_max_m = float(depth_max_m)
        self.depth_noise = depth_noise
        self._rng = np.random.default_rng(depth_noise.seed) if depth_noise else None
        # Filled by every render(): milliseconds per stage, for benchmarks.
        self.last_timings_ms: dict[str, float] = {}

        self._gl = None
        self._con = None
        camera = CameraSpec(self.width, self.height, self.hfov_deg)
        self.appearance = appearance
        self.scene: SceneDescription = build_scene(
            house,
            camera,
            near_m=near_clip_m,
            camera_height_m=self.camera_height_m,
            appearance=appearance,
            appearance_seed=appearance_seed,
            object_shapes=object_shapes,
        )

        mujoco = _import_mujoco()
        self._mj = mujoco
        try:
            self.model = self.scene.compile()
        except ValueError as exc:
            raise RenderError(f"house {house.name}: MuJoCo rejected the scene: {exc}") from exc
        if self.model.ngeom != len(self.scene.geom_labels):
            raise RenderError(
                f"scene has {self.model.ngeom} geoms but {len(self.scene.geom_labels)} labels"
            )
        self.data = mujoco.MjData(self.model)
        self._near = float(self.model.vis.map.znear * self.model.stat.extent)
        self._far = float(self.model.vis.map.zfar * self.model.stat.extent)

        self._gl, self._con = self._make_gl_context(mujoco)
        self._con.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR

        self._scn = mujoco.MjvScene(self.model, maxgeom=self.model.ngeom + 16)
        self._opt = mujoco.MjvOption()
        # The segmentation pass draws the object geoms alone (a few hundred triangles instead
        # of a Gibson floor's tens of thousands) and keeps a label only where that pass's depth
        # equals the full pass's: the object is the visible surface there.
        self._seg_scn = mujoco.MjvScene(self.model, maxgeom=self.model.ngeom + 16)
        self._seg_opt = mujoco.MjvOption()
        self._seg_opt.geomgroup[SCENERY_GROUP] = 0
        self._has_objects = bool(np.any(self.scene.geom_labels != LABEL_NONE))
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = 0
        self._pert = mujoco.MjvPerturb()
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        for scn in (self._scn, self._seg_scn):
            for flag in (
                mujoco.mjtRndFlag.mjRND_SHADOW,
                mujoco.mjtRndFlag.mjRND_REFLECTION,
                mujoco.mjtRndFlag.mjRND_FOG,
                mujoco.mjtRndFlag.mjRND_HAZE,
                # No skybox: sky pixels are filled from a precomputed image (_background),
                # which keeps "nothing hit" exact in the depth buffer (the skybox writes depth).
                mujoco.mjtRndFlag.mjRND_SKYBOX,
            ):
                scn.flags[flag] = 0
        self._seg_scn.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 1
        self._seg_scn.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1

        self._rgb_buf = np.empty((self.height, self.width, 3), np.uint8)
        self._seg_buf = np.empty((self.height, self.width, 3), np.uint8)
        self._depth_buf = np.empty((self.height, self.width), np.float32)
        self._seg_depth_buf = np.empty((self.height, self.width), np.float32)
        self._background = _background(self.height, self.width)
        self._segid_lut: np.ndarray | None = None
        self._scene_ngeom = -1

    # ---- set-up -----------------------------------------------------------------------------
    def _make_gl_context(self, mujoco):
        # MuJoCo chose its backend at import time; the variable is read only to word the error.
        backend = os.environ.get("MUJOCO_GL", "<unset>")
        hint = "set MUJOCO_GL=egl (or osmesa) before the first import of mujoco"
        gl_cls = getattr(mujoco, "GLContext", None)
        if gl_cls is None:
            raise RenderError(f"MuJoCo has no offscreen GL backend (MUJOCO_GL={backend}); {hint}")
        gl = None
        try:
            gl = gl_cls(self.width, self.height)
            gl.make_current()
            con = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_50.value)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, con)
        # Backends fail with RuntimeError, AttributeError (osmesa missing), mujoco.FatalError (no
        # display for glfw), ...: all mean the same thing to the caller.
        except Exception as exc:
            if gl is not None:
                try:
                    gl.free()
                except Exception:  # a half-made context may not free cleanly; nothing to do
                    pass
            raise RenderError(
                f"could not create an offscreen OpenGL context (MUJOCO_GL={backend}): "
                f"{type(exc).__name__}: {exc}; {hint}"
            ) from exc
        if con.currentBuffer != mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value:
            raise RenderError(f"MuJoCo could not switch to its offscreen framebuffer; {hint}")
        return gl, con

    @property
    def intrinsics(self) -> PinholeIntrinsics:
        """The camera's pinhole model: pixel ``(row v, col u)`` sees the camera-frame direction
        ``((u - cx_px) / fx_px, (v - cy_px) / fy_px, 1)``, x right, y down, z forward, from the
        frame size and hfov by :func:`lrognav.mapping.projection.pinhole_from_hfov` (SemExp's
        ``get_camera_matrix`` rule), the mapper's projection rule too."""
        return PinholeIntrinsics.from_hfov(self.width, self.height, self.hfov_deg)

    @property
    def vfov_deg(self) -> float:
        return vertical_fov_deg(self.hfov_deg, self.width, self.height)

    # ---- rendering --------------------------------------------------------------------------
    def _place_camera(self, x_m: float, y_m: float, yaw_rad: float) -> None:
        mujoco = self._mj
        self.data.mocap_pos[0] = (x_m, y_m, self.camera_height_m)
        half = 0.5 * yaw_rad
        self.data.mocap_quat[0] = (np.cos(half), 0.0, 0.0, np.sin(half))
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)

    def _update(self, scn, opt) -> None:
        mujoco = self._mj
        mujoco.mjv_updateScene(
            self.model, self.data, opt, self._pert, self._cam, mujoco.mjtCatBit.mjCAT_ALL.value, scn
        )

    def _build_segid_lut(self) -> np.ndarray:
        # IDCOLOR writes segid + 1 as a 24-bit colour (0 = background). segid is the geom's slot
        # in the scene; map slot -> model geom id -> label once, it only changes with ngeom.
        mujoco = self._mj
        n = self._seg_scn.ngeom
        lut = np.full(n + 1, LABEL_NONE, np.uint8)
        geom_type = mujoco.mjtObj.mjOBJ_GEOM
        labels = self.scene.geom_labels
        for g in self._seg_scn.geoms[:n]:
            if g.segid >= 0 and g.objtype == geom_type and 0 <= g.objid < len(labels):
                lut[g.segid + 1] = labels[g.objid]
        return lut

    def render(
        self, x_m: float, y_m: float, yaw_rad: float, *, labels: bool = True
    ) -> RenderedFrame:
        """RGB, depth and (unless ``labels=False``, which skips the second pass) labels.

        Without labels the frame's ``labels`` array is all ``LABEL_NONE``.
        """
        mujoco = self._mj
        if self._con is None:
            raise RenderError("render() called after close()")
        t0 = time.perf_counter()
        self._gl.make_current()
        self._place_camera(float(x_m), float(y_m), float(yaw_rad))
        self._update(self._scn, self._opt)
        t1 = time.perf_counter()

        mujoco.mjr_render(self._rect, self._scn, self._con)
        mujoco.mjr_readPixels(self._rgb_buf, self._depth_buf, self._rect, self._con)
        t2 = time.perf_counter()
        # GL rows run bottom-up.
        rgb = np.ascontiguousarray(self._rgb_buf[::-1])
        zbuf = self._depth_buf[::-1]
        # Reversed Z clears to 0: exactly the pixels where no geom was drawn.
        sky = zbuf <= 0.0
        np.copyto(rgb, self._background, where=sky[..., None])
        depth_m = self._linearize(zbuf, ~sky)
        t3 = time.perf_counter()

        label_img = np.zeros((self.height, self.width), np.uint8)
        if labels and self._has_objects:
            self._update(self._seg_scn, self._seg_opt)
            if self._seg_scn.ngeom != self._scene_ngeom:
                self._segid_lut = self._build_segid_lut()
                self._scene_ngeom = self._seg_scn.ngeom
            mujoco.mjr_render(self._rect, self._seg_scn, self._con)
            mujoco.mjr_readPixels(self._seg_buf, self._seg_depth_buf, self._rect, self._con)
            t4 = time.perf_counter()
            seg = self._seg_buf[::-1]
            segid = seg[..., 0].astype(np.int32)
            if len(self._segid_lut) > 256:
                segid |= seg[..., 1].astype(np.int32) << 8
                segid |= seg[..., 2].astype(np.int32) << 16
            # Ids beyond the table (never expected) read as no object rather than raising.
            np.minimum(segid, len(self._segid_lut) - 1, out=segid)
            # Same triangles, same transform: a visible object's depth is bit-identical in both
            # passes; an occluded one is farther (a smaller reversed-Z value). The tolerance
            # only guards against rasteriser rounding.
            visible = self._seg_depth_buf[::-1] >= zbuf * np.float32(1.0 - 1e-5)
            np.copyto(label_img, self._segid_lut[segid], where=visible)
        else:
            t4 = time.perf_counter()
        t5 = time.perf_counter()
        self.last_timings_ms = {
            "scene": (t1 - t0) * 1e3,
            "color_depth_pass": (t2 - t1) * 1e3,
            "color_depth_post": (t3 - t2) * 1e3,
            "segmentation_pass": (t4 - t3) * 1e3,
            "segmentation_post": (t5 - t4) * 1e3,
            "total": (t5 - t0) * 1e3,
        }
        return RenderedFrame(rgb=rgb, depth_m=depth_m, labels=label_img)

    def _linearize(self, zbuf: np.ndarray, hit: np.ndarray) -> np.ndarray:
        # Reversed-Z buffer (1 at the near plane, 0 at the far one) of a perspective projection:
        # z_b = n (f - d) / (d (f - n)), so d = f n / (n + z_b (f - n)), the distance along the
        # optical axis. float32 is enough: the relative error stays near 1e-7.
        n, f = self._near, self._far
        depth = np.multiply(zbuf, np.float32(f - n), dtype=np.float32)
        depth += np.float32(n)
        np.divide(np.float32(f * n), depth, out=depth)
        if self.depth_noise is not None:
            depth = self._apply_noise(depth, hit)
        # No-hit pixels read the far plane, beyond depth_max_m, so the range test drops them too.
        valid = (depth >= self.depth_min_m) & (depth <= self.depth_max_m) & hit
        if self.depth_noise is not None and self.depth_noise.dropout_prob > 0:
            valid &= self._rng.random(depth.shape) >= self.depth_noise.dropout_prob
        depth[~valid] = 0.0
        return depth

    def _apply_noise(self, depth: np.ndarray, hit: np.ndarray) -> np.ndarray:
        noise = self.depth_noise
        rng = self._rng
        out = depth
        if noise.multiplicative_std > 0:
            out = out * (1.0 + rng.normal(0.0, noise.multiplicative_std, depth.shape))
        if noise.additive_std_m > 0:
            out = out + rng.normal(0.0, noise.additive_std_m, depth.shape)
        return np.where(hit, out, depth).astype(np.float32)

    # ---- lifetime ---------------------------------------------------------------------------
    def close(self) -> None:
        """Free the GL resources; safe to call twice."""
        if self._con is not None:
            if self._gl is not None:
                self._gl.make_current()
            self._con.free()
            self._con = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None

    def __enter__(self) -> Renderer:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown may have torn down the GL library already
            pass

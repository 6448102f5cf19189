"""``generate_tour``: a home, its panoramas and its ground truth, written as a tour directory."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from pipeline.files import atomic_write_bytes
from pipeline.synth import noise, render, writer
from pipeline.synth.home import GenOptions, Home, generate_home
from pipeline.synth.scene import build_scene

MAX_ROOMS = 60


@dataclass
class SynthOptions:
    seed: int = 0
    rooms: int = 6
    panos_per_room: tuple[int, int] = (1, 3)
    width: int = 1024
    height: int = 512
    furnished: bool = False
    layout_noise: float = 0.0  # 0: exact HorizonNet files; 1: calibrated to real predictions
    preview: bool = False
    labels: bool = False  # also write labels/<stem>.png (render.LABEL_CODES)
    jpeg_quality: int | None = None  # None: drawn per pano
    door_width_m: float | None = None  # every interior door this wide; None: 0.7-1.0 m each
    twin_share: float = 0.0  # chance that a cell is cut exactly in half (twin rooms)
    built_ins: bool = False  # kitchen counters, vanities, tubs; layouts follow their fronts
    corridors: bool = False  # hallways as narrow as real ones
    #: every room its own light level and colour, each pano exposed and balanced for its room
    room_lighting: bool = False
    #: chance that a closet is photographed from its doorway, the camera outside it
    doorway_share: float = 0.0
    #: chance that a bedroom or kitchen has a closet or pantry as small as real ones, carved
    #: from a corner and photographed from its doorway
    small_closet_share: float = 0.0

    def home_options(self) -> GenOptions:
        """The options of the home itself, without those of its rendering and files."""
        return GenOptions(
            self.rooms,
            self.panos_per_room,
            self.furnished,
            self.door_width_m,
            self.twin_share,
            self.built_ins,
            self.corridors,
            self.doorway_share,
            self.small_closet_share,
        )

    def check(self) -> None:
        if not 2 <= self.rooms <= MAX_ROOMS:  # a tour needs two panos and a door between them
            raise ValueError(f"rooms: {self.rooms} is outside 2..{MAX_ROOMS}")
        lo, hi = self.panos_per_room
        if not 1 <= lo <= hi <= 12:
            raise ValueError(f"panos per room: {lo}-{hi} must satisfy 1 <= MIN <= MAX <= 12")
        if self.width != 2 * self.height or self.width < 256:
            raise ValueError(f"size: {self.width}x{self.height} must be W x W/2 with W >= 256")
        if self.layout_noise < 0:
            raise ValueError("layout noise: the level must be >= 0")
        if self.door_width_m is not None and not 0.7 <= self.door_width_m <= 1.0:
            raise ValueError(f"door width: {self.door_width_m} m is outside 0.7-1.0 m")
        if not 0.0 <= self.twin_share <= 1.0:
            raise ValueError(f"twin share: {self.twin_share} is outside 0-1")
        if not 0.0 <= self.doorway_share <= 1.0:
            raise ValueError(f"doorway share: {self.doorway_share} is outside 0-1")
        if not 0.0 <= self.small_closet_share <= 1.0:
            raise ValueError(f"small closet share: {self.small_closet_share} is outside 0-1")


#: ZInD-sized floors (``zind_like``): rooms per floor before the reach-in closets are carved
#: (they add about 2-5: 15-26 rooms and 23-38 panos in all on the validation and test floors
#: of ``bench/floor_assembly.py``), and the door widths of real homes.
ZIND_LIKE_ROOMS = (15, 21)
ZIND_LIKE_DOOR_WIDTHS_M = (0.76, 0.81, 0.86, 0.91)
ZIND_LIKE_TWIN_SHARE = 0.4
ZIND_LIKE_DOORWAY_SHARE = 0.5
ZIND_LIKE_SMALL_CLOSET_SHARE = 0.5


def zind_like(options: SynthOptions, rooms: int | None = None) -> SynthOptions:
    """A copy of ``options`` as hard as a real home: 15-21 rooms (``rooms`` if given),
    closets and hallways, every interior door one width, twin rooms (cells cut exactly in
    half), closets photographed from their doorway and reach-in closets and pantries as
    small as real ones, all drawn from the seed."""
    rng = np.random.default_rng([options.seed, 91])
    drawn_rooms = int(rng.integers(ZIND_LIKE_ROOMS[0], ZIND_LIKE_ROOMS[1] + 1))
    return replace(
        options,
        rooms=rooms if rooms is not None else drawn_rooms,
        door_width_m=float(rng.choice(ZIND_LIKE_DOOR_WIDTHS_M)),
        twin_share=ZIND_LIKE_TWIN_SHARE,
        doorway_share=ZIND_LIKE_DOORWAY_SHARE,
        small_closet_share=ZIND_LIKE_SMALL_CLOSET_SHARE,
    )


@dataclass
class SynthResult:
    home: Home
    truths: list[writer.PanoTruth]
    out_dir: Path
    render_seconds: list[float] = field(default_factory=list)
    total_seconds: float = 0.0


def scale_meters_per_coordinate(seed: int) -> float:
    """ZInD's floor unit: an arbitrary per-floor scale (real tours have 2-5 m per unit)."""
    return float(np.random.default_rng([seed, 3]).uniform(2.5, 4.5))


def generate_tour(out_dir: Path | str, options: SynthOptions) -> SynthResult:
    options.check()
    cv2.setNumThreads(1)
    start = time.perf_counter()
    out_dir = Path(out_dir)
    home = generate_home(options.seed, options.home_options())
    truths = writer.pano_truths(home)
    result = SynthResult(home, truths, out_dir)

    style = render.make_style(home, options.room_lighting)
    scene = build_scene(home, style.baseboard_m, style.leaf_colour)
    render_options = render.RenderOptions(
        options.width, options.height, options.jpeg_quality, auto_exposure=options.room_lighting
    )
    images = []
    for k, truth in enumerate(truths):
        t0 = time.perf_counter()
        rendered = render.render_pano(home, scene, style, k, render_options)
        quality = options.jpeg_quality or int(
            np.random.default_rng([home.seed, 2000 + k]).integers(82, 96)
        )
        atomic_write_bytes(
            out_dir / "panos" / f"{truth.stem}.jpg", render.encode_jpeg(rendered.image, quality)
        )
        result.render_seconds.append(time.perf_counter() - t0)
        if options.preview:
            images.append(rendered.image)
        if options.labels:
            labels = render.label_image(scene, rendered.hits, truth.room)
            ok, png = cv2.imencode(".png", labels)
            if ok:
                atomic_write_bytes(out_dir / "labels" / f"{truth.stem}.png", png.tobytes())

    document = writer.zind_data(home, truths, scale_meters_per_coordinate(options.seed))
    atomic_write_bytes(out_dir / "zind_data.json", writer.dumps(document).encode())
    predictions = []
    for k, truth in enumerate(truths):
        if options.layout_noise > 0:
            rng = np.random.default_rng([home.seed, 3000 + k])
            prediction = noise.noisy_prediction(truth, home, options.layout_noise, rng)
        else:
            prediction = writer.exact_prediction(truth)
        predictions.append(prediction)
        text = writer.dumps(writer.horizon_net_json(prediction))
        atomic_write_bytes(out_dir / "horizon_net" / f"{truth.stem}.json", text.encode())

    if options.preview:
        from pipeline.synth.preview import contact_sheet

        sheet = contact_sheet(images, truths, predictions if options.layout_noise > 0 else None)
        ok, png = cv2.imencode(".png", sheet)
        if ok:
            atomic_write_bytes(out_dir / "preview.png", png.tobytes())
    _remove_stale(out_dir, {t.stem for t in truths})
    result.total_seconds = time.perf_counter() - start
    return result


def _remove_stale(out_dir: Path, stems: set[str]) -> None:
    """Drop files an earlier synth run left in OUT_DIR (another seed's panos would otherwise
    join this tour); only our own sub-folders and file names are touched."""
    for sub, suffix in (("panos", ".jpg"), ("horizon_net", ".json"), ("labels", ".png")):
        for path in (out_dir / sub).glob(f"floor_01_partial_room_*{suffix}"):
            if path.stem not in stems:
                path.unlink()

"""Camera driver: HSV segmentation of rendered frames, bad frames, and the frame sources."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from drivers.camera import BlobSegmenter, CameraPipeline, FrameError
from drivers.camera_config import (
    CameraDriverConfig,
    ColourTarget,
    HsvRange,
    Intrinsics,
    SegmenterConfig,
)
from drivers.frames import FrameFileSource, FrameFileWriter, OpenCvSource
from interfaces.messages import Blob
from sim.render import FrameRenderer, RenderConfig
from sim.sensors import CameraConfig, camera_view
from sim.world import SCENARIOS, Pose, World

PIXEL = 1.0 / Intrinsics().fx  # one pixel's angle near the image centre (rad)


def world_at(robot: Pose) -> World:
    world = World(seed=0)
    scenario = SCENARIOS["a"]
    world.reset(robot=robot, box=scenario.box, goal=scenario.goal)
    return world


POSES = [Pose(1.0, 2.0, 0.0), Pose(1.2, 1.6, 0.3), Pose(1.5, 2.3, -0.5), Pose(3.0, 3.0, -2.0)]


@pytest.mark.parametrize("pose", POSES)
def test_blobs_of_rendered_frames_match_the_camera_geometry(pose: Pose) -> None:
    world = world_at(pose)
    frame = FrameRenderer(config=RenderConfig(pixel_noise=4.0), seed=3).render(world)
    blobs = {blob.colour: blob for blob in BlobSegmenter().segment(frame)}
    views = {view.colour: view for view in camera_view(world, CameraConfig())}
    assert blobs.keys() == views.keys()
    for colour, view in views.items():
        blob = blobs[colour]
        assert blob.bearing == pytest.approx(0.5 * (view.left + view.right), abs=1.5 * PIXEL)
        assert blob.size == pytest.approx(view.left - view.right, abs=2.5 * PIXEL)
        if colour == "goal":  # a cylinder: the size gives its centre's distance
            assert blob.range == pytest.approx(view.distance, rel=0.05)


def test_box_range_face_on() -> None:
    world = world_at(Pose(1.0, 2.0, 0.0))  # box centre 1.0 m straight ahead, face-on
    (blob,) = BlobSegmenter().segment(FrameRenderer().render(world))
    assert blob.colour == "box" and blob.bearing == pytest.approx(0.0, abs=PIXEL)
    assert blob.range == pytest.approx(1.0, rel=0.02)


def test_hue_wraps_through_red() -> None:
    """A red range straddling hue 0 finds red on both sides of it; a range on one side
    finds only that side."""
    image = np.full((480, 640, 3), 128, dtype=np.uint8)
    image[200:260, 100:160] = (0, 0, 220)  # hue 0
    image[200:260, 400:470] = (30, 10, 220)  # hue ~176, the wider region

    def box_of(lower: tuple[int, int, int], upper: tuple[int, int, int]) -> Blob | None:
        target = ColourTarget(ranges=[HsvRange(lower=lower, upper=upper)], width=0.3, shape="face")
        blobs = BlobSegmenter(SegmenterConfig(box=target)).segment(image)
        return next((blob for blob in blobs if blob.colour == "box"), None)

    wrapping = box_of((170, 120, 70), (10, 255, 255))
    below_zero = box_of((0, 120, 70), (10, 255, 255))
    assert wrapping is not None and wrapping.bearing < 0  # the wider region, right of centre
    assert below_zero is not None and below_zero.bearing > 0  # only the hue-0 region, left


def test_blank_frames_and_specks_give_no_blobs() -> None:
    segmenter = BlobSegmenter()
    assert segmenter.segment(np.zeros((480, 640, 3), dtype=np.uint8)) == []
    assert segmenter.segment(np.full((480, 640, 3), 255, dtype=np.uint8)) == []
    rng = np.random.default_rng(0)
    specks = np.full((480, 640, 3), 128, dtype=np.uint8)
    rows, cols = rng.integers(0, 480, 200), rng.integers(0, 640, 200)
    specks[rows, cols] = (0, 0, 220)  # isolated red pixels: noise, not a box
    assert segmenter.segment(specks) == []


@pytest.mark.parametrize(
    "frame",
    [
        np.zeros((480, 640), dtype=np.uint8),  # grey
        np.zeros((480, 640, 4), dtype=np.uint8),  # BGRA
        np.zeros((480, 640, 3), dtype=np.float32),
        np.zeros((240, 320, 3), dtype=np.uint8),  # not the calibrated size
        np.zeros((0, 0, 3), dtype=np.uint8),
        None,
    ],
)
def test_odd_frames_are_refused(frame: object) -> None:
    with pytest.raises(FrameError):
        BlobSegmenter().segment(frame)  # type: ignore[arg-type]


def test_frame_file_counts_drops_and_bad_files(tmp_path: Path) -> None:
    path = tmp_path / "camera.frame"
    writer = FrameFileWriter(path)
    source = FrameFileSource(path)
    image = np.full((480, 640, 3), 90, dtype=np.uint8)
    assert source.read(0.0) is None  # nothing yet
    writer.write(image, 1.0)
    first = source.read(0.1)
    assert first is not None and first.seq == 1 and first.stamp == 1.0
    assert np.array_equal(first.image, image)
    assert source.read(0.0) is None  # no new frame
    for stamp in (2.0, 3.0, 4.0):
        writer.write(image, stamp)
    latest = source.read(0.1)
    assert latest is not None and latest.seq == 4 and source.dropped == 2
    path.write_bytes(b"not a frame at all, just some bytes that are long enough")
    assert source.read(0.0) is None and source.bad_files == 1
    writer.close()
    assert not path.exists()


def test_opencv_source_reads_files_and_survives_a_missing_device(tmp_path: Path) -> None:
    world = world_at(Pose(1.0, 2.0, 0.0))
    frame = FrameRenderer().render(world)
    for index in range(3):
        assert cv2.imwrite(str(tmp_path / f"frame_{index:03d}.png"), frame)
    pipeline = CameraPipeline(
        OpenCvSource(str(tmp_path / "frame_%03d.png"), reopen_after=2), BlobSegmenter()
    )
    try:
        lists = [pipeline.poll(0.1) for _ in range(3)]
        assert all(blobs is not None and blobs.blobs[0].colour == "box" for blobs in lists)
        assert pipeline.poll(0.0) is None  # end of the sequence: a failed read, counted
        assert pipeline.dropped == 1 and pipeline.stats.frames == 3
    finally:
        pipeline.close()
    missing = OpenCvSource(str(tmp_path / "no-such-device"))
    assert missing.read(0.0) is None and missing.read(0.0) is None


def test_pipeline_refuses_odd_frames_and_measures_rate(tmp_path: Path) -> None:
    path = tmp_path / "camera.frame"
    writer = FrameFileWriter(path)
    config = CameraDriverConfig(source="file", device=str(path))
    pipeline = CameraPipeline(config.open_source(), BlobSegmenter(config.segmenter))
    try:
        writer.write(np.zeros((100, 100, 3), dtype=np.uint8), 0.0)  # wrong size
        assert pipeline.poll(0.1) is None and pipeline.stats.bad_frames == 1
        frame = FrameRenderer().render(world_at(Pose(1.0, 2.0, 0.0)))
        for stamp in (1.0, 1.1):
            writer.write(frame, stamp)
            blobs = pipeline.poll(0.1)
            assert blobs is not None and blobs.stamp == stamp and len(blobs.blobs) == 1
        assert pipeline.stats.frames == 2 and pipeline.stats.fps > 0
        assert pipeline.segmenter.timing.frames == 2
    finally:
        pipeline.close()
        writer.close()


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="HsvRange"):
        HsvRange(lower=(0, 0, 0), upper=(200, 255, 255))
    with pytest.raises(ValueError, match="width"):
        ColourTarget(
            ranges=[HsvRange(lower=(0, 0, 0), upper=(10, 255, 255))], width=0.0, shape="face"
        )
    with pytest.raises(ValueError, match="fps"):
        CameraDriverConfig(fps=0.0)
    assert math.isclose(Intrinsics().bearing(Intrinsics().cx), 0.0)

import os
import shutil

import cv2
import numpy as np
import pytest

from dreamjax import data
from dreamjax.world import importing
from tests.conftest import SAMPLE


def sample_args(**kw):
    args = dict(actions_csv=os.path.join(SAMPLE, "actions.csv"), frames=os.path.join(SAMPLE, "frames"),
                poses_csv=os.path.join(SAMPLE, "poses.csv"), goal_csv=os.path.join(SAMPLE, "goal.csv"))
    args.update(kw)
    return args


def test_sample_round_trip(tmp_path):
    out = str(tmp_path / "robot")
    importing.import_recording(out, **sample_args())
    rec = data.load(out)
    names = sorted(os.listdir(os.path.join(SAMPLE, "frames")))
    assert rec.images.shape == (len(names), 64, 64, 3)
    # Frame 3 as OpenCV reads it, BGR -> RGB, area-resized: exactly what was stored.
    bgr = cv2.imread(os.path.join(SAMPLE, "frames", names[3]))
    expect = cv2.resize(bgr[..., ::-1], (64, 64), interpolation=cv2.INTER_AREA)
    assert np.array_equal(rec.images[3], expect)
    np.testing.assert_allclose(rec.actions[0], [-10, 15, 5])
    np.testing.assert_allclose(rec.poses[0], np.loadtxt(os.path.join(SAMPLE, "poses.csv"), delimiter=",",
                                                        skiprows=1)[0], atol=1e-6)
    assert rec.goal.tolist() == (np.loadtxt(os.path.join(SAMPLE, "goal.csv"), skiprows=1) > 0).tolist()


def test_video_round_trip_and_append(tmp_path):
    names = sorted(os.listdir(os.path.join(SAMPLE, "frames")))
    frames = [cv2.imread(os.path.join(SAMPLE, "frames", n)) for n in names]
    video = str(tmp_path / "run.avi")
    writer = cv2.VideoWriter(video, cv2.VideoWriter_fourcc(*"MJPG"), 5, (80, 60))
    for f in frames:
        writer.write(f)
    writer.release()
    out = str(tmp_path / "robot")
    importing.import_recording(out, **sample_args(frames=None, video=video, goal_csv=None))
    importing.import_recording(out, **sample_args(), append=True)
    rec = data.load(out)
    assert rec.manifest["episodes"] == 2 and rec.images.shape[0] == 2 * len(names)
    # Lossy video codec: close to the JPEG frames, not equal.
    assert np.abs(rec.images[:7].astype(int) - rec.images[7:].astype(int)).mean() < 12
    assert not rec.goal[:7].any()  # no goal.csv: no goal labels
    with pytest.raises(data.RecordingError, match="pass --append"):
        importing.import_recording(out, **sample_args())


def test_frame_count_must_be_actions_plus_one(tmp_path):
    frames = tmp_path / "frames"
    shutil.copytree(os.path.join(SAMPLE, "frames"), frames)
    os.remove(sorted(frames.iterdir())[-1])
    with pytest.raises(data.RecordingError, match=r"frames has 6 frames but .*actions\.csv has 6 actions"):
        importing.import_recording(str(tmp_path / "o"), **sample_args(frames=str(frames)))
    assert not (tmp_path / "o").exists()


def test_missing_column_names_file_and_column(tmp_path):
    bad = tmp_path / "actions.csv"
    bad.write_text("d_alpha_deg,speed,d_omega_deg\n0,1,0\n")
    with pytest.raises(data.RecordingError, match=r"actions\.csv: missing column\(s\) d_v_cm"):
        importing.import_recording(str(tmp_path / "o"), **sample_args(actions_csv=str(bad)))


def test_bad_values_in_csv(tmp_path):
    lines = open(os.path.join(SAMPLE, "actions.csv")).read().splitlines()
    bad = tmp_path / "actions.csv"
    bad.write_text("\n".join(lines[:2] + ["0,abc,0"] + lines[3:]) + "\n")
    with pytest.raises(data.RecordingError, match="line 3: column d_v_cm = 'abc' is not a number"):
        importing.import_recording(str(tmp_path / "o"), **sample_args(actions_csv=str(bad)))
    bad.write_text("\n".join(lines[:2] + ["0,45,0"] + lines[3:]) + "\n")
    with pytest.raises(data.RecordingError, match="d_v_cm=45 .* outside"):
        importing.import_recording(str(tmp_path / "o"), **sample_args(actions_csv=str(bad)))
    bad.write_text("\n".join(lines[:2] + ["nan,10,0"] + lines[3:]) + "\n")
    with pytest.raises(data.RecordingError, match="non-finite d_alpha_deg"):
        importing.import_recording(str(tmp_path / "o"), **sample_args(actions_csv=str(bad)))


def test_unreadable_video_and_image(tmp_path):
    video = tmp_path / "broken.mp4"
    video.write_bytes(b"\x00" * 100)
    with pytest.raises(data.RecordingError, match="broken.mp4"):
        importing.import_recording(str(tmp_path / "o"), **sample_args(frames=None, video=str(video)))
    frames = tmp_path / "frames"
    shutil.copytree(os.path.join(SAMPLE, "frames"), frames)
    (frames / "frame_002.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(data.RecordingError, match="frame_002.jpg: could not decode"):
        importing.import_recording(str(tmp_path / "o"), **sample_args(frames=str(frames)))
    with pytest.raises(data.RecordingError, match="video file not found"):
        importing.import_recording(str(tmp_path / "o"), **sample_args(frames=None, video=str(tmp_path / "no.mp4")))


def test_pose_rows_must_match_frames(tmp_path):
    lines = open(os.path.join(SAMPLE, "poses.csv")).read().splitlines()
    bad = tmp_path / "poses.csv"
    bad.write_text("\n".join(lines[:-1]) + "\n")
    with pytest.raises(data.RecordingError, match=r"poses\.csv has 6 rows but .* has 7 frames"):
        importing.import_recording(str(tmp_path / "o"), **sample_args(poses_csv=str(bad)))

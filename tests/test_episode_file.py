"""The HDF5 episode format: written atomically, read back exactly, refused when not an episode."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from enavi_sync.formats import episode_file as ef

H, W = 18, 32


def _attrs() -> dict:
    return {
        "episode": "ep0",
        "source_bag": "/bags/ep0",
        "metadata": {"map": "office_a", "path": "P2", "subject": "S1", "lighting": "low"},
        "homography": np.diag([0.5, 0.5, 1.0]),
        "rgb_calibrated": True,
        "sync_mode": "trigger",
        "sync_params": {"output_width": W, "output_height": H},
        "software": "enavi test",
    }


def _write(path: Path, rows: int, **kwargs) -> list[dict]:
    rng = np.random.default_rng(0)
    written = []
    with ef.EpisodeWriter(path, height=H, width=W, attrs=_attrs(), **kwargs) as writer:
        for i in range(rows):
            row = {
                "rgb": rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
                "events": rng.integers(0, 65536, (H, W, 2), dtype=np.uint16),
                "action": np.array([0.1 * i, -0.2], np.float32),
                "cmd": np.array([np.nan, np.nan], np.float32),
                "t_host_ns": 10**18 + i * 33_333_333,
                "window_us": (i * 33_333, (i + 1) * 33_333),
                "event_count": 1000 + i,
                "clipped_bins": i,
                "frame_index": i + 2,
                "flags": ef.FLAG_AFTER_DROPPED_FRAME if i == 1 else 0,
            }
            writer.append(**row)
            written.append(row)
        writer.set_repairs({"dropped_frames": 1})
    return written


def test_rows_and_attributes_read_back_exactly(tmp_path: Path) -> None:
    path = tmp_path / "ep0.h5"
    written = _write(path, 4)
    header = ef.read_header(path)
    assert (header.frames, header.height, header.width) == (4, H, W)
    assert (header.map, header.route, header.subject, header.lighting) == ("office_a", "P2", "S1", "low")
    assert header.repairs == {"dropped_frames": 1}
    assert header.sync_params_sha256 == ef.params_sha256({"output_height": H, "output_width": W})
    np.testing.assert_array_equal(header.homography, np.diag([0.5, 0.5, 1.0]))
    with ef.open_episode(path) as episode:
        assert len(episode) == 4
        for i, row in enumerate(written):
            np.testing.assert_array_equal(episode[ef.RGB][i], row["rgb"])
            np.testing.assert_array_equal(episode[ef.EVENTS][i], row["events"])
            np.testing.assert_array_equal(episode[ef.ACTION][i], row["action"])
            assert np.isnan(episode[ef.CMD][i]).all()
            assert episode[ef.T_HOST_NS][i] == row["t_host_ns"]
            assert tuple(episode[ef.WINDOW_US][i]) == row["window_us"]
            assert episode[ef.FLAGS][i] == row["flags"]
        assert episode[ef.RGB].chunks == (1, H, W, 3)


def test_failed_write_leaves_nothing(tmp_path: Path) -> None:
    path = tmp_path / "ep0.h5"
    with (
        pytest.raises(RuntimeError, match="converter failed"),
        ef.EpisodeWriter(path, height=H, width=W, attrs=_attrs()),
    ):
        raise RuntimeError("converter failed")
    assert list(tmp_path.iterdir()) == []


def test_wrong_row_shape_is_refused_and_leaves_nothing(tmp_path: Path) -> None:
    path = tmp_path / "ep0.h5"
    with (
        pytest.raises(ef.EpisodeError, match=r"rgb: row of shape \(2, 2, 3\)"),
        ef.EpisodeWriter(path, height=H, width=W, attrs=_attrs()) as writer,
    ):
        writer.append(
            rgb=np.zeros((2, 2, 3), np.uint8),
            events=np.zeros((H, W, 2), np.uint16),
            action=[0, 0],
            cmd=[0, 0],
            t_host_ns=0,
            window_us=(0, 1),
            event_count=0,
            frame_index=0,
        )
    assert not path.exists()


def test_existing_file_is_not_overwritten_unless_asked(tmp_path: Path) -> None:
    path = tmp_path / "ep0.h5"
    _write(path, 1)
    with pytest.raises(ef.EpisodeError, match="exists already"):
        _write(path, 2)
    assert ef.read_header(path).frames == 1
    _write(path, 2, overwrite=True)
    assert ef.read_header(path).frames == 2


def test_incomplete_or_foreign_files_are_refused(tmp_path: Path) -> None:
    incomplete = tmp_path / "incomplete.h5"
    _write(incomplete, 1)
    with h5py.File(incomplete, "a") as file:
        file.attrs["complete"] = False
    with pytest.raises(ef.EpisodeError, match="incomplete"):
        ef.open_episode(incomplete)
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as file:
        file["x"] = [1]
    with pytest.raises(ef.EpisodeError, match="not an eNavi episode"):
        ef.read_header(foreign)
    garbage = tmp_path / "garbage.h5"
    garbage.write_bytes(b"not hdf5")
    with pytest.raises(ef.EpisodeError, match="not a readable HDF5 file"):
        ef.read_header(garbage)
    with pytest.raises(ef.EpisodeError, match="no such episode file"):
        ef.read_header(tmp_path / "missing.h5")

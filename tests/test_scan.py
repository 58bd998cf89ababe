import numpy as np
import pytest

from loaders.registry import find_loader
from search3d_rec.errors import FrameReadError, InputError
from search3d_rec.scan import FrameInfo, Scan, is_valid_pose, scale_intrinsics


def _scan(n=4, bad=()):
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    infos = [FrameInfo(i, i * 1000, K, np.eye(4), 8, 6, name=str(i)) for i in range(n)]

    def read(info):
        if info.index in bad:
            raise FrameReadError(f"frame {info.name}: unreadable")
        return np.zeros((6, 8, 3), np.uint8), np.full((6, 8), info.index, np.float32)

    return Scan("t", "test", infos, read)


def test_scan_is_lazy_and_skips_unreadable():
    scan = _scan(5, bad=(2,))
    assert len(scan) == 5
    assert scan[3].depth[0, 0] == 3
    frames = list(scan)
    assert [f.index for f in frames] == [0, 1, 3, 4]
    assert len(scan.skipped_frames) == 1


def test_frame_cache_reads_each_sampled_frame_once_within_its_budget():
    reads = []
    base = _scan(6, bad=(4,))
    read = base.read_pixels

    def counting(info):
        reads.append(info.index)
        return read(info)

    frame_bytes = 6 * 8 * 3 + 6 * 8 * 4
    scan = base.with_reader(counting).with_frame_cache([0, 2, 3, 4], max_bytes=2 * frame_bytes)
    for _ in range(3):
        frames = list(scan.iter_frames([0, 1, 2, 3, 4]))
        assert [f.depth[0, 0] for f in frames] == [0, 1, 2, 3]
    # 0 and 2 fit the budget and are read once; 3 did not fit, 1 is not sampled, 4 fails every time
    assert sorted(reads) == [0, 1, 1, 1, 2, 3, 3, 3, 4, 4, 4]
    assert len(scan.skipped_frames) == 3 and not scan.with_mesh(None)[0].depth.flags.writeable
    with pytest.raises(ValueError):
        scan[2].color[0, 0, 0] = 1  # a cached frame cannot be changed in place


def test_scale_intrinsics_per_axis():
    K = np.array([[1000.0, 0, 648], [0, 1000, 484], [0, 0, 1]])
    K2 = scale_intrinsics(K, (1296, 968), (640, 480))
    assert K2[0, 0] == pytest.approx(1000 * 640 / 1296)
    assert K2[1, 1] == pytest.approx(1000 * 480 / 968)
    assert K2[1, 2] == pytest.approx(484 * 480 / 968)


def test_pose_validity():
    assert is_valid_pose(np.eye(4))
    assert not is_valid_pose(np.full((4, 4), -np.inf))
    assert not is_valid_pose(None)


def test_unknown_input_is_one_line_error(tmp_path):
    with pytest.raises(InputError) as err:
        find_loader(str(tmp_path / "nothing-here"))
    assert "\n" not in str(err.value)

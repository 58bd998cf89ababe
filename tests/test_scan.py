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

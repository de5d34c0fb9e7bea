"""vpr-ff3d's map holds the pixels its descriptors saw: a file copied byte for byte where the dataset decodes
it plainly, the frame's own pixels (a lossless PNG) where it transforms the file (RobotCar's Bayer mosaic)."""

import numpy as np

from topobench.harness.specs import Frame, Sequence
from topobench.localization.images import decode_image
from topobench.plugins.methods.vpr_ff3d import ImageMap, VprFF3D


class _Demosaiced(Frame):
    def load_image(self):
        return np.full((4, 6, 3), (200, 100, 50), np.uint8)    # not what the file decodes to


def test_transformed_frames_are_stored_as_their_pixels(tmp_path):
    import cv2

    raw = tmp_path / "raw.png"
    cv2.imwrite(str(raw), np.full((4, 6), 50, np.uint8))          # a one-channel "mosaic"
    plain = tmp_path / "plain.png"
    cv2.imwrite(str(plain), np.full((4, 6, 3), 7, np.uint8))
    pose, odo = np.zeros(3), np.zeros(3)
    seqs = [Sequence("bayer", [_Demosaiced(0, 0.0, raw, pose, odo)], image_transform="demosaic"),
            Sequence("plain", [Frame(0, 0.0, plain, pose, odo)])]
    m = VprFF3D().build_map(seqs, np.ones((2, 4), np.float32), context=None)
    m.save(tmp_path / "map")
    loaded = ImageMap.load(tmp_path / "map")
    assert np.array_equal(loaded.image(0), np.full((4, 6, 3), (200, 100, 50), np.uint8))
    assert (tmp_path / "map" / "images" / "000001.png").read_bytes() == plain.read_bytes()   # copied as is
    assert np.array_equal(loaded.image(1), decode_image(plain))

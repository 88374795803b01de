"""The synthetic swept spaces the accelerator tests and benchmarks use."""

import numpy as np

from cefsim.synthetic import synthetic_motion_set


def test_synthetic_swept_spaces_are_ascending_unique_and_realistic():
    ms = synthetic_motion_set(256, 32, seed=0)
    sizes = np.diff(ms.swept_indptr)
    assert sizes.min() >= 1 and 50 <= np.median(sizes) <= 400
    for m in range(ms.n_motions):
        s = ms.swept_voxels[ms.swept_indptr[m] : ms.swept_indptr[m + 1]]
        assert np.all(np.diff(s) > 0) and s[-1] < 32**3

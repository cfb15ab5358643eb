"""Dynamic time warping of demos onto a reference demo (for the DTW-RBF baseline), with dtw-python."""

from __future__ import annotations

import numpy as np
import torch

from tirl_irl.data import DemoBatch


def slowest(batch: DemoBatch) -> int:
    """Index of the longest demo (the paper's default reference)."""
    return int(torch.argmax(batch.horizons))


def align_to(batch: DemoBatch, reference: int) -> DemoBatch:
    """Warp every demo onto the reference's time axis: each becomes reference-length.

    For each reference step j, the aligned demo takes the demo state matched to j on the DTW path
    (the last match when several demo steps map to one j, so the endpoint is the demo's own goal).
    """
    from dtw import dtw  # imported here: dtw-python brings scipy (+29 MB, 0.4 s), which only DTW-RBF needs

    ref_T = int(batch.horizons[reference])
    ref = batch.keypoints[reference, : ref_T + 1].double().numpy()
    out, joints = [], []
    for i in range(len(batch)):
        Ti = int(batch.horizons[i])
        q = batch.keypoints[i, : Ti + 1].double().numpy()
        al = dtw(q, ref, open_begin=False, open_end=False)
        idx = np.zeros(ref_T + 1, dtype=int)
        for qi, rj in zip(al.index1, al.index2):
            idx[rj] = max(idx[rj], qi)
        out.append(q[idx])
        if batch.joints is not None:
            joints.append(batch.joints[i, idx])
    kp = torch.as_tensor(np.stack(out), dtype=batch.keypoints.dtype)
    B = len(batch)
    return DemoBatch(
        kp,
        torch.ones(B, ref_T, dtype=batch.mask.dtype),
        torch.full((B,), ref_T),
        kp[:, -1].clone(),
        batch.q0.clone(),
        batch.env_id,
        torch.stack(joints) if joints else None,
        batch.backend,
    )

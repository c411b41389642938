#!/usr/bin/env python3
"""Golden Fréchet distances from an independent implementation (numpy + scipy.linalg.sqrtm),
the way MDM / pytorch-fid compute FID. Features come from a tiny xorshift generator that
tests/golden.rs reproduces bit for bit, so only parameters and results are committed.

    pip install numpy scipy && python3 metrics/tests/golden/frechet_golden.py > metrics/tests/golden/frechet.json
"""
import json

import numpy as np
import scipy
from scipy import linalg

MASK = (1 << 64) - 1


def features(n, d, seed, shift, scale, mix):
    x = (seed * 6364136223846793005 + 1442695040888963407) & MASK
    rows = []
    for _ in range(n):
        raw = []
        for _ in range(d):
            s = 0.0
            for _ in range(4):
                x ^= (x << 13) & MASK
                x ^= x >> 7
                x ^= (x << 17) & MASK
                s += (x >> 11) / float(1 << 53) - 0.5
            raw.append(shift + scale * s)
        rows.append([raw[j] + mix * raw[(j + 1) % d] for j in range(d)])
    return np.array(rows)


def fid(a, b):
    mu1, mu2 = a.mean(axis=0), b.mean(axis=0)
    s1, s2 = np.cov(a, rowvar=False), np.cov(b, rowvar=False)
    covmean, _ = linalg.sqrtm(s1.dot(s2), disp=False)
    if not np.isfinite(covmean).all():
        off = np.eye(s1.shape[0]) * 1e-6
        covmean = linalg.sqrtm((s1 + off).dot(s2 + off))
    covmean = covmean.real
    diff = mu1 - mu2
    return float(diff.dot(diff) + np.trace(s1) + np.trace(s2) - 2 * np.trace(covmean))


cases = []
for (na, nb, d, sa, sb, shift_b, scale_b, mix) in [
    (300, 250, 64, 1, 2, 0.0, 1.0, 0.5),
    (300, 300, 64, 3, 4, 0.3, 1.5, 0.5),
    (200, 400, 64, 5, 6, -0.2, 0.7, 0.9),
    (150, 150, 16, 7, 8, 1.0, 2.0, 0.0),
]:
    a = features(na, d, sa, 0.0, 1.0, mix)
    b = features(nb, d, sb, shift_b, scale_b, mix)
    cases.append({"na": na, "nb": nb, "d": d, "seed_a": sa, "seed_b": sb, "shift_b": shift_b,
                  "scale_b": scale_b, "mix": mix, "fid": fid(a, b)})
print(json.dumps({"generator": f"numpy {np.__version__}, scipy {scipy.__version__} linalg.sqrtm",
                  "cases": cases}, indent=1))

//! Fréchet distance against golden values from numpy/scipy (`tests/golden/frechet_golden.py`,
//! output committed as `tests/golden/frechet.json`): agreement to 1e-6 relative.

use nalgebra::DMatrix;
use wbumi_metrics::frechet_distance;

const MASK: u64 = u64::MAX;

fn features(n: usize, d: usize, seed: u64, shift: f64, scale: f64, mix: f64) -> DMatrix<f64> {
    let mut x = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407)
        & MASK;
    let mut data = Vec::with_capacity(n * d);
    for _ in 0..n {
        let mut raw = Vec::with_capacity(d);
        for _ in 0..d {
            let mut s = 0.0;
            for _ in 0..4 {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                s += (x >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
            }
            raw.push(shift + scale * s);
        }
        for j in 0..d {
            data.push(raw[j] + mix * raw[(j + 1) % d]);
        }
    }
    DMatrix::from_row_slice(n, d, &data)
}

#[test]
fn frechet_distance_matches_scipy_sqrtm() {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/golden/frechet.json"
    ))
    .unwrap();
    let golden: serde_json::Value = serde_json::from_str(&text).unwrap();
    let cases = golden["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 4);
    for c in cases {
        let g = |k: &str| c[k].as_f64().unwrap();
        let u = |k: &str| c[k].as_u64().unwrap();
        let d = u("d") as usize;
        let a = features(u("na") as usize, d, u("seed_a"), 0.0, 1.0, g("mix"));
        let b = features(
            u("nb") as usize,
            d,
            u("seed_b"),
            g("shift_b"),
            g("scale_b"),
            g("mix"),
        );
        let ours = frechet_distance(&a, &b).unwrap();
        let want = g("fid");
        let rel = (ours - want).abs() / want.abs();
        eprintln!("fid ours {ours:.12} scipy {want:.12} relative difference {rel:.2e}");
        assert!(rel < 1e-6, "ours {ours} scipy {want} rel {rel:e}");
    }
}

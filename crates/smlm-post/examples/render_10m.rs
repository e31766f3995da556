//! Render time of 10⁷ localizations (in memory, uniform over a 51.2 µm
//! field, uncertainties 5–25 nm): `cargo run --release -p smlm-post
//! --example render_10m -- [THREADS]`.

use smlm_core::Localization;
use smlm_post::render::{render, Method, RenderSpec};

fn main() {
    let threads = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(2);
    let mut s = 7u64;
    let mut u = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let locs: Vec<Localization> = (0..10_000_000)
        .map(|_| {
            let unc = 5.0 + 20.0 * u();
            Localization {
                x_nm: 51_200.0 * u(),
                y_nm: 51_200.0 * u(),
                unc_x_nm: unc,
                unc_y_nm: unc,
                ..Localization::default()
            }
        })
        .collect();
    for (name, method) in [
        ("histogram", Method::Histogram),
        ("gaussian", Method::Gaussian { sigma_nm: None }),
    ] {
        let spec = RenderSpec {
            pixel_nm: 10.0,
            region_nm: None,
            method,
            threads,
        };
        let t = std::time::Instant::now();
        let img = render(&locs, &spec).expect("renders");
        println!(
            "{name}: 10⁷ localizations → {}×{} px of 10 nm in {:.2} s on {threads} threads",
            img.width,
            img.height,
            t.elapsed().as_secs_f64()
        );
    }
}

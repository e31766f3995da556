//! TIFF frame reading: a 512×512 uint16 stack of 64 frames, memory-mapped
//! (as `smlm localize` opens movies) and read by pread, through each way a
//! worker can get a frame: `map_u16` (lent from the map, no copy), `read_u16`
//! (copied as counts) and `read` (converted to f32 ADU).
//! `cargo bench -p smlm-io` — frames/s = 1 / (time per frame).

use smlm_core::FrameSource;
use smlm_io::{StackWriter, TiffSource};

const W: usize = 512;
const H: usize = 512;
const N: usize = 64;

fn stack() -> (tempfile::TempDir, std::path::PathBuf) {
    let d = tempfile::tempdir().expect("temp dir");
    let p = d.path().join("m.tif");
    let frame: Vec<u16> = (0..W * H).map(|i| (100 + i * 7 % 3000) as u16).collect();
    let mut sw = StackWriter::create(&p, W, H, N).expect("stack");
    for _ in 0..N {
        sw.push_u16(&frame).expect("frame");
    }
    sw.finish().expect("finish");
    (d, p)
}

#[divan::bench(args = ["map_u16", "read_u16", "read_f32", "pread_u16", "pread_f32"])]
fn frame_512(bencher: divan::Bencher, how: &str) {
    let (_dir, p) = stack();
    let mut src = if how.starts_with("pread") {
        TiffSource::open_buffered(&p).expect("open")
    } else {
        TiffSource::open(&p).expect("open")
    };
    let (mut u, mut f) = (vec![0u16; W * H], vec![0f32; W * H]);
    let mut k = 0;
    bencher.counter(divan::counter::ItemsCount::new(W * H)).bench_local(|| {
        k = (k + 1) % N;
        let s = match how {
            "map_u16" => {
                let m = src.map_u16(k).expect("map").expect("a mapped uint16 frame");
                // Read every sample once, as the correction does (a
                // vectorized sum: the others' copies read them too).
                m.samples().iter().fold(0u32, |a, &v| a.wrapping_add(v as u32)) as u64
            }
            "read_u16" | "pread_u16" => {
                src.read_u16(k, &mut u).expect("read");
                u[k] as u64
            }
            _ => {
                src.read(k, &mut f).expect("read");
                f[k] as u64
            }
        };
        divan::black_box(s)
    });
}

fn main() {
    divan::main();
}

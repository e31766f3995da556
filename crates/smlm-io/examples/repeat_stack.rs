//! Writes a long movie by repeating the frames of a short one, to measure
//! memory on multi-GB inputs without simulating every frame:
//! `cargo run --release -p smlm-io --example repeat_stack -- IN.tif OUT.tif FRAMES`.

use smlm_core::FrameSource;
use smlm_io::{StackWriter, TiffSource};
use std::path::Path;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().collect();
    if a.len() != 4 {
        return Err("usage: repeat_stack IN.tif OUT.tif FRAMES".into());
    }
    let mut src = TiffSource::open(Path::new(&a[1]))?;
    let n: usize = a[3].parse()?;
    let (w, h) = (src.width(), src.height());
    let mut wr = StackWriter::create(Path::new(&a[2]), w, h, n)?;
    let mut f = vec![0.0f32; w * h];
    let mut u = vec![0u16; w * h];
    for i in 0..n {
        src.read(i % src.len(), &mut f)?;
        u.iter_mut().zip(&f).for_each(|(d, s)| *d = *s as u16);
        wr.push_u16(&u)?;
    }
    wr.finish()?;
    Ok(())
}

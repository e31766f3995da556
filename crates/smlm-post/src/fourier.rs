//! The 2-D FFT that drift correction and FRC share.

use rustfft::num_complex::Complex;

/// A 2-D FFT in place (rows, then columns) of a size×size grid.
pub(crate) fn fft2(data: &mut [Complex<f64>], size: usize, fft: &dyn rustfft::Fft<f64>) {
    for row in data.chunks_exact_mut(size) {
        fft.process(row);
    }
    let mut col = vec![Complex::new(0.0, 0.0); size];
    for c in 0..size {
        for r in 0..size {
            col[r] = data[r * size + c];
        }
        fft.process(&mut col);
        for r in 0..size {
            data[r * size + c] = col[r];
        }
    }
}

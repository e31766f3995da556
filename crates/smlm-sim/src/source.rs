//! A simulated movie as a [`FrameSource`]: each frame is rendered when it
//! is read, from the seeded scene and sensor, so a movie of any length
//! costs neither disk nor memory beyond one frame. Frame `i` depends only
//! on (seed, i) ([`Scene::render`]): re-reads and forks give the same frame.

use crate::camera::SimCamera;
use crate::scene::{Scene, Scratch};
use smlm_core::{FrameError, FrameSource, TruthRow};
use std::sync::Arc;

/// Frames of a [`Scene`] seen by a [`SimCamera`], rendered on demand as
/// uint16 ADU (the sensor's own counts).
pub struct SimSource {
    scene: Arc<Scene>,
    sensor: Arc<SimCamera>,
    scratch: Scratch,
    /// The last rendered frame's truth (cleared on every read: memory stays flat).
    truth: Vec<TruthRow>,
    /// A frame of ADU for [`FrameSource::read`]'s float copy.
    raw: Vec<u16>,
}

impl SimSource {
    /// The scene's `spec.frames` frames on `sensor` (which the scene was made with).
    pub fn new(scene: Scene, sensor: SimCamera) -> SimSource {
        let scratch = scene.scratch();
        SimSource {
            scene: Arc::new(scene),
            sensor: Arc::new(sensor),
            scratch,
            truth: Vec::new(),
            raw: Vec::new(),
        }
    }

    /// The simulated sensor (its [`SimCamera::measured`] maps are what a
    /// user's calibration would give).
    pub fn sensor(&self) -> &SimCamera {
        &self.sensor
    }

    /// The emitters of the frame read last (px positions in nm, photons in e⁻).
    pub fn last_truth(&self) -> &[TruthRow] {
        &self.truth
    }

    fn check(&self, index: usize, len: usize) -> Result<(), FrameError> {
        if index >= self.len() {
            return Err(FrameError::OutOfRange { index, len: self.len() });
        }
        if len != self.width() * self.height() {
            return Err(FrameError::BufferSize {
                got: len,
                w: self.width(),
                h: self.height(),
            });
        }
        Ok(())
    }
}

impl FrameSource for SimSource {
    fn len(&self) -> usize {
        self.scene.spec.frames
    }
    fn width(&self) -> usize {
        self.sensor.width
    }
    fn height(&self) -> usize {
        self.sensor.height
    }
    fn read(&mut self, index: usize, out: &mut [f32]) -> Result<(), FrameError> {
        self.check(index, out.len())?;
        let mut raw = std::mem::take(&mut self.raw);
        raw.resize(out.len(), 0);
        self.read_u16(index, &mut raw)?;
        for (o, &v) in out.iter_mut().zip(&raw) {
            *o = v as f32;
        }
        self.raw = raw;
        Ok(())
    }
    fn read_u16(&mut self, index: usize, out: &mut [u16]) -> Result<bool, FrameError> {
        self.check(index, out.len())?;
        self.truth.clear();
        self.scene
            .render(&self.sensor, index, &mut self.scratch, out, &mut self.truth);
        Ok(true)
    }
    /// Shares the scene and sensor; its own render buffers.
    fn fork(&self) -> Option<Box<dyn FrameSource>> {
        Some(Box::new(SimSource {
            scene: self.scene.clone(),
            sensor: self.sensor.clone(),
            scratch: self.scene.scratch(),
            truth: Vec::new(),
            raw: Vec::new(),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{CameraSpec, Layout, Psf, SceneSpec};

    fn source() -> SimSource {
        let mut cam = SimCamera::new(&CameraSpec {
            width: 64,
            height: 48,
            seed: 3,
            ..CameraSpec::default()
        });
        let spec = SceneSpec {
            frames: 10,
            layout: Layout::Random {
                per_frame: 6.0,
                min_distance_px: 8.0,
            },
            psf: Psf::from_fwhm_nm(230.0),
            photons: (500.0, 5000.0),
            background: (10.0, 100.0),
            margin_px: 6.0,
            seed: 4,
            ..SceneSpec::default()
        };
        let scene = Scene::new(spec, &mut cam).unwrap();
        SimSource::new(scene, cam)
    }

    /// Frame i is the same read first, read again after others, read
    /// through a fork, and read as f32; frames differ from each other.
    #[test]
    fn frames_agree_on_re_read_and_through_a_fork() {
        let mut a = source();
        let mut fork = a.fork().unwrap();
        let n = 64 * 48;
        let (mut f3, mut again, mut other, mut forked) = (vec![0u16; n], vec![0u16; n], vec![0u16; n], vec![0u16; n]);
        assert!(a.read_u16(3, &mut f3).unwrap());
        let truth3 = a.last_truth().to_vec();
        assert!(!truth3.is_empty());
        a.read_u16(7, &mut other).unwrap();
        assert_ne!(f3, other);
        a.read_u16(3, &mut again).unwrap();
        assert_eq!(f3, again);
        assert_eq!(a.last_truth(), &truth3[..]);
        fork.read_u16(9, &mut other).unwrap();
        fork.read_u16(3, &mut forked).unwrap();
        assert_eq!(f3, forked);
        let mut f = vec![0f32; n];
        fork.read(3, &mut f).unwrap();
        assert!(f.iter().zip(&f3).all(|(&x, &y)| x == y as f32));
        assert!(matches!(
            a.read_u16(10, &mut f3),
            Err(FrameError::OutOfRange { index: 10, len: 10 })
        ));
        assert!(matches!(a.read(0, &mut [0.0; 5]), Err(FrameError::BufferSize { .. })));
    }
}

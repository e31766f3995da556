use std::fs;
use std::path::Path;

use smlm_core::{Camera, CameraError};
use smlm_io::{load_camera, read_camera_toml, write_camera, write_camera_toml, write_map_f32, CameraToml, IoError};

fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

fn toml(dir: &Path, text: &str) {
    fs::create_dir_all(dir).unwrap();
    fs::write(dir.join("camera.toml"), text).unwrap();
}

fn sample_camera(blemish: bool, flat: bool) -> Camera {
    let (w, h) = (7, 4);
    let n = w * h;
    Camera::from_maps(
        w,
        h,
        2.17,
        (0..n).map(|i| 100.0 + i as f32 * 0.5).collect(),
        (0..n).map(|i| 1.5 + (i % 5) as f32).collect(),
        flat.then(|| (0..n).map(|i| 0.9 + (i % 3) as f32 * 0.1).collect()),
        blemish.then(|| (0..n).map(|i| i % 9 == 4).collect()),
    )
    .unwrap()
}

#[test]
fn camera_dir_round_trip_with_blemish_and_flat() {
    let d = tmp();
    let dir = d.path().join("cam");
    let cam = sample_camera(true, true);
    let meta = CameraToml {
        gain: 0.0, // replaced by the camera's gain
        serial: Some("X-123".into()),
        notes: Some("dark series, 20 °C".into()),
        ..Default::default()
    };
    write_camera(&dir, &cam, &meta).unwrap();
    for f in [
        "camera.toml",
        "offset.tif",
        "variance.tif",
        "flatfield.tif",
        "blemish.tif",
    ] {
        assert!(dir.join(f).is_file(), "{f}");
    }
    let back = load_camera(&dir, None).unwrap();
    assert_eq!((back.width, back.height), (7, 4));
    assert_eq!(back.gain_e_per_adu, 2.17);
    assert_eq!(back.offset_adu, cam.offset_adu);
    assert_eq!(back.variance_e2, cam.variance_e2);
    assert_eq!(back.flat, cam.flat);
    assert_eq!(back.blemish, cam.blemish);
    assert!(!back.uniform);
    let t = read_camera_toml(&dir).unwrap();
    assert_eq!(t.serial.as_deref(), Some("X-123"));
    assert_eq!(t.notes.as_deref(), Some("dark series, 20 °C"));
    assert_eq!((t.width, t.height), (Some(7), Some(4)));

    // Rewriting without flat and blemish removes the stale files.
    let plain = sample_camera(false, false);
    write_camera(&dir, &plain, &meta).unwrap();
    assert!(!dir.join("flatfield.tif").exists());
    assert!(!dir.join("blemish.tif").exists());
    let back = load_camera(&dir, None).unwrap();
    assert!(back.flat.iter().all(|&f| f == 1.0));
    assert!(back.blemish.iter().all(|&b| !b));
    // Only the five expected names (no temporary files).
    let n = fs::read_dir(&dir).unwrap().count();
    assert_eq!(n, 3);
}

#[test]
fn camera_toml_round_trip_skips_none() {
    let d = tmp();
    let t = CameraToml {
        gain: 0.5,
        offset: Some(99.5),
        read_noise: None,
        width: Some(2048),
        height: Some(2048),
        saturation: Some(4095.0),
        serial: None,
        notes: Some("a \"quoted\" note".into()),
    };
    write_camera_toml(d.path(), &t).unwrap();
    let text = fs::read_to_string(d.path().join("camera.toml")).unwrap();
    let text: String = text
        .lines()
        .filter(|l| !l.starts_with('#'))
        .collect::<Vec<_>>()
        .join("\n");
    assert!(!text.contains("read_noise"), "{text}");
    assert!(!text.contains("serial"), "{text}");
    assert_eq!(read_camera_toml(d.path()).unwrap(), t);
}

#[test]
fn uniform_camera_from_toml_scalars_and_sensor_hint() {
    let d = tmp();
    toml(d.path(), "gain = 0.25\noffset = 100.0\nread_noise = 1.5\n");
    let cam = load_camera(d.path(), Some((64, 32))).unwrap();
    assert!(cam.uniform);
    assert_eq!((cam.width, cam.height), (64, 32));
    assert_eq!(cam.offset_adu.len(), 64 * 32);
    assert!(cam.offset_adu.iter().all(|&o| o == 100.0));
    assert!(cam.variance_e2.iter().all(|&v| (v - 2.25).abs() < 1e-6));

    // The toml's size wins over the hint.
    toml(
        d.path(),
        "gain = 0.25\noffset = 100\nread_noise = 1.5\nwidth = 16\nheight = 8\n",
    );
    let cam = load_camera(d.path(), Some((64, 32))).unwrap();
    assert_eq!((cam.width, cam.height), (16, 8));

    // Without size: an error saying what to add.
    toml(d.path(), "gain = 0.25\noffset = 100\nread_noise = 1.5\n");
    let e = load_camera(d.path(), None).unwrap_err();
    assert!(matches!(e, IoError::CameraDir { .. }), "{e}");
    assert!(e.to_string().contains("add `width` and `height`"), "{e}");
}

#[test]
fn uniform_camera_needs_offset_and_read_noise() {
    let d = tmp();
    toml(d.path(), "gain = 0.25\noffset = 100.0\n");
    let e = load_camera(d.path(), Some((8, 8))).unwrap_err();
    assert!(matches!(e, IoError::CameraDir { .. }), "{e}");
    let msg = e.to_string();
    assert!(msg.contains("camera.toml must give `read_noise = <e⁻ rms>`"), "{msg}");
    toml(d.path(), "gain = 0.25\n");
    let msg = load_camera(d.path(), Some((8, 8))).unwrap_err().to_string();
    assert!(msg.contains("`offset = <ADU>` and `read_noise = <e⁻ rms>`"), "{msg}");
}

#[test]
fn missing_dir_and_missing_toml() {
    let d = tmp();
    let e = load_camera(&d.path().join("nope"), None).unwrap_err();
    assert!(matches!(e, IoError::CameraDir { .. }), "{e}");
    assert!(e.to_string().ends_with("nope: does not exist"), "{e}");
    let e = load_camera(d.path(), None).unwrap_err();
    assert!(e.to_string().contains("has no camera.toml"), "{e}");
}

#[test]
fn toml_errors_are_one_line_with_the_path() {
    let d = tmp();
    toml(d.path(), "gain = 0.25\nsigmaX = 3\n");
    let e = read_camera_toml(d.path()).unwrap_err();
    assert!(matches!(e, IoError::Config { .. }), "{e}");
    let msg = e.to_string();
    assert!(!msg.contains('\n'), "{msg}");
    assert!(
        msg.starts_with(&d.path().join("camera.toml").display().to_string()),
        "{msg}"
    );
    assert!(msg.contains("line 2, column 1"), "{msg}");
    assert!(msg.contains("sigmaX"), "{msg}");

    toml(d.path(), "gain = = 3\n");
    let msg = read_camera_toml(d.path()).unwrap_err().to_string();
    assert!(!msg.contains('\n') && msg.contains("line 1"), "{msg}");

    toml(d.path(), "offset = 3\n");
    let msg = read_camera_toml(d.path()).unwrap_err().to_string();
    assert!(msg.contains("gain"), "{msg}");
}

#[test]
fn bad_gain_is_an_error() {
    let d = tmp();
    for g in ["0", "-1.5", "nan"] {
        toml(
            d.path(),
            &format!("gain = {g}\noffset = 1\nread_noise = 1\nwidth = 4\nheight = 4\n"),
        );
        let e = load_camera(d.path(), None).unwrap_err();
        assert!(e.to_string().contains("gain must be a positive number"), "{g}: {e}");
    }
}

#[test]
fn offset_without_variance_and_vice_versa() {
    let d = tmp();
    toml(d.path(), "gain = 1\n");
    write_map_f32(&d.path().join("offset.tif"), 2, 2, &[1.0; 4]).unwrap();
    let e = load_camera(d.path(), None).unwrap_err();
    assert!(e.to_string().contains("has offset.tif but no variance.tif"), "{e}");
    fs::remove_file(d.path().join("offset.tif")).unwrap();
    write_map_f32(&d.path().join("variance.tif"), 2, 2, &[1.0; 4]).unwrap();
    let e = load_camera(d.path(), None).unwrap_err();
    assert!(e.to_string().contains("has variance.tif but no offset.tif"), "{e}");
}

#[test]
fn maps_of_different_sizes_name_both_files() {
    let d = tmp();
    toml(d.path(), "gain = 1\n");
    write_map_f32(&d.path().join("offset.tif"), 4, 3, &[1.0; 12]).unwrap();
    write_map_f32(&d.path().join("variance.tif"), 4, 3, &[1.0; 12]).unwrap();
    write_map_f32(&d.path().join("flatfield.tif"), 3, 4, &[1.0; 12]).unwrap();
    let e = load_camera(d.path(), None).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("offset.tif is 4×3 px but flatfield.tif is 3×4 px"),
        "{msg}"
    );

    fs::remove_file(d.path().join("flatfield.tif")).unwrap();
    toml(d.path(), "gain = 1\nwidth = 8\nheight = 8\n");
    let msg = load_camera(d.path(), None).unwrap_err().to_string();
    assert!(
        msg.contains("camera.toml gives a 8×8 px sensor but offset.tif is 4×3 px"),
        "{msg}"
    );
}

#[test]
fn nan_maps_are_blemishes_and_negative_ones_errors() {
    let d = tmp();
    toml(d.path(), "gain = 1\n");
    // A NaN offset (an unmeasured pixel) and a zero variance (a dead one)
    // make those pixels blemishes, counted; the others stay as they are.
    write_map_f32(&d.path().join("offset.tif"), 3, 1, &[1.0, f32::NAN, 1.0]).unwrap();
    write_map_f32(&d.path().join("variance.tif"), 3, 1, &[1.0, 1.0, 0.0]).unwrap();
    let cam = load_camera(d.path(), None).unwrap();
    assert_eq!(cam.unusable_px, 2);
    assert_eq!(cam.blemish, vec![false, true, true]);
    assert!(cam.offset_adu.iter().all(|v| v.is_finite()));

    write_map_f32(&d.path().join("offset.tif"), 2, 1, &[1.0, 1.0]).unwrap();
    write_map_f32(&d.path().join("variance.tif"), 2, 1, &[1.0, -3.0]).unwrap();
    let e = load_camera(d.path(), None).unwrap_err();
    assert!(e
        .to_string()
        .starts_with(&format!("invalid camera in {}: ", d.path().display())));
    assert!(matches!(
        load_camera(d.path(), None),
        Err(IoError::Camera {
            err: CameraError::Negative { .. },
            ..
        })
    ));
}

#[test]
fn uniform_scalars_with_a_flat_field() {
    let d = tmp();
    toml(d.path(), "gain = 2\noffset = 10\nread_noise = 2\n");
    write_map_f32(&d.path().join("flatfield.tif"), 3, 2, &[1.0, 1.1, 0.9, 1.0, 1.0, 1.0]).unwrap();
    let cam = load_camera(d.path(), Some((100, 100))).unwrap();
    assert_eq!((cam.width, cam.height), (3, 2));
    assert_eq!(cam.flat[1], 1.1);
    assert!(cam.variance_e2.iter().all(|&v| v == 4.0));
}

/// A map that is a symbolic link leading nowhere (a loop, or dangling) is
/// an error naming it, not a missing map.
#[test]
fn a_map_link_that_leads_nowhere_is_named() {
    let t = tmp();
    toml(t.path(), "gain = 0.5\n");
    write_map_f32(&t.path().join("variance.tif"), 4, 4, &[2.0; 16]).unwrap();
    let off = t.path().join("offset.tif");
    std::os::unix::fs::symlink(&off, &off).unwrap();
    let msg = load_camera(t.path(), None).unwrap_err().to_string();
    assert!(msg.contains("offset.tif") && msg.contains("symbolic link"), "{msg}");
    assert!(!msg.contains("but no offset.tif"), "{msg}");
}

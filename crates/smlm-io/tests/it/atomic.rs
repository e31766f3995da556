use std::fs;
use std::io::Write;

use smlm_io::{AtomicFile, IoError};

#[test]
fn dropped_file_leaves_nothing() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("out.bin");
    {
        let mut f = AtomicFile::create(&p).unwrap();
        f.writer().write_all(&[1u8; 5000]).unwrap();
        // The temporary file exists while writing, under a hidden name.
        let names: Vec<String> = fs::read_dir(d.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names.len(), 1);
        assert!(names[0].starts_with(".out.bin.tmp-"), "{names:?}");
    }
    assert!(!p.exists());
    assert_eq!(fs::read_dir(d.path()).unwrap().count(), 0);
}

#[test]
fn commit_replaces_atomically() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("out.txt");
    fs::write(&p, "old").unwrap();
    let mut f = AtomicFile::create(&p).unwrap();
    f.write_all(b"new contents").unwrap();
    assert_eq!(fs::read_to_string(&p).unwrap(), "old");
    f.commit().unwrap();
    assert_eq!(fs::read_to_string(&p).unwrap(), "new contents");
    assert_eq!(fs::read_dir(d.path()).unwrap().count(), 1);
}

#[test]
fn create_fails_at_once_in_a_missing_directory() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("missing").join("out.txt");
    let e = AtomicFile::create(&p).unwrap_err();
    assert!(matches!(e, IoError::Create { .. }), "{e}");
    let msg = e.to_string();
    assert!(msg.starts_with(&format!("cannot create {}: ", p.display())), "{msg}");
    assert!(msg.contains("os error 2"), "{msg}");
}

#[test]
fn two_writers_of_one_path_do_not_collide() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("x");
    let mut a = AtomicFile::create(&p).unwrap();
    let mut b = AtomicFile::create(&p).unwrap();
    a.write_all(b"a").unwrap();
    b.write_all(b"b").unwrap();
    a.commit().unwrap();
    b.commit().unwrap();
    assert_eq!(fs::read_to_string(&p).unwrap(), "b");
    assert_eq!(fs::read_dir(d.path()).unwrap().count(), 1);
}

/// An output path that is a symbolic link, a directory or a dangling link
/// is refused with what it is (renaming over a link would replace the link,
/// not write where it points).
#[test]
fn outputs_that_are_links_or_directories_say_what_they_are() {
    let t = tempfile::tempdir().unwrap();
    let target = t.path().join("real.csv");
    std::fs::write(&target, b"x").unwrap();
    let link = t.path().join("link.csv");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    let msg = smlm_io::AtomicFile::create(&link).unwrap_err().to_string();
    assert!(msg.contains("symbolic link to") && msg.contains("real.csv"), "{msg}");
    let dangling = t.path().join("dangling.csv");
    std::os::unix::fs::symlink(t.path().join("nowhere/x.csv"), &dangling).unwrap();
    let msg = smlm_io::AtomicFile::create(&dangling).unwrap_err().to_string();
    assert!(msg.contains("symbolic link"), "{msg}");
    let msg = smlm_io::AtomicFile::create(t.path()).unwrap_err().to_string();
    assert!(msg.contains("directory") || msg.contains("no file name"), "{msg}");
    assert_eq!(std::fs::read(&target).unwrap(), b"x");
}

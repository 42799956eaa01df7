//! deploy/install.sh into a scratch root: twice leaves the same tree, --uninstall removes
//! it, and an operator's edited config survives a reinstall.

mod common;

use std::collections::BTreeMap;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::Command;

fn install(root: &Path, args: &[&str]) {
    let status = Command::new("bash")
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/install.sh"))
        .args(args)
        .env("DESTDIR", root)
        .env("BIN", env!("CARGO_BIN_EXE_falcon-companion"))
        .status()
        .expect("bash runs");
    assert!(status.success(), "install.sh {args:?}");
}

/// Every file under `root`: mode and contents.
fn tree(root: &Path) -> BTreeMap<PathBuf, (u32, Vec<u8>)> {
    fn walk(dir: &Path, root: &Path, out: &mut BTreeMap<PathBuf, (u32, Vec<u8>)>) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            let meta = std::fs::symlink_metadata(&path).unwrap();
            if meta.is_dir() {
                walk(&path, root, out);
            } else {
                out.insert(
                    path.strip_prefix(root).unwrap().to_owned(),
                    (
                        meta.permissions().mode() & 0o7777,
                        std::fs::read(&path).unwrap(),
                    ),
                );
            }
        }
    }
    let mut out = BTreeMap::new();
    if root.exists() {
        walk(root, root, &mut out);
    }
    out
}

#[test]
fn installing_twice_is_the_same_tree_and_uninstall_removes_it() {
    let root = common::fresh_dir("deploy", "root");
    install(&root, &[]);
    let first = tree(&root);
    for file in [
        "usr/local/bin/falcon-companion",
        "etc/systemd/system/falcon-companion.service",
        "etc/falcon-companion/config.toml",
        "usr/lib/sysusers.d/falcon-companion.conf",
    ] {
        assert!(
            first.contains_key(Path::new(file)),
            "{file} installed: {first:?}"
        );
    }
    assert_eq!(first[Path::new("usr/local/bin/falcon-companion")].0, 0o755);
    install(&root, &[]);
    assert_eq!(tree(&root), first, "a second install changes nothing");

    // An operator's edit survives a reinstall.
    let config = root.join("etc/falcon-companion/config.toml");
    std::fs::write(&config, "connect = \"udp:0.0.0.0:14540\"\n").unwrap();
    install(&root, &[]);
    assert_eq!(
        std::fs::read_to_string(&config).unwrap(),
        "connect = \"udp:0.0.0.0:14540\"\n"
    );

    install(&root, &["--uninstall"]);
    assert!(
        tree(&root).is_empty(),
        "left behind: {:?}",
        tree(&root).keys()
    );
}

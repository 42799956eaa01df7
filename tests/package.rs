//! scripts/package: the Debian package of the binary under test, as Debian's tools see it
//! (dpkg-deb, lintian), installed into a scratch root by dpkg itself (the maintainer
//! scripts run without a chroot, as dpkg's `--force-script-chrootless` runs them): the
//! user, the enabled unit (which systemd-analyze verifies), the conffile that keeps an
//! operator's edits across a reinstall, and a purge that leaves nothing behind.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const DEB_TOOLS: &str =
    "needs Debian's packaging tools (apt install dpkg-dev help2man lintian; scripts/test does)";

fn run(command: &mut Command) -> Output {
    let output = command
        .output()
        .unwrap_or_else(|e| panic!("{command:?}: {e}; {DEB_TOOLS}"));
    assert!(
        output.status.success(),
        "{command:?}: {}\n{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    output
}

fn text(output: &Output) -> String {
    String::from_utf8_lossy(&output.stdout).into_owned()
}

/// The .deb of the binary under test, built by scripts/package into `out`.
fn package(out: &Path) -> PathBuf {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/package");
    let built = run(Command::new("bash")
        .arg(script)
        .args(["--bin", env!("CARGO_BIN_EXE_falcon-companion"), "--out"])
        .arg(out));
    PathBuf::from(text(&built).trim())
}

/// dpkg on the scratch root `root`, its maintainer scripts run outside a chroot. The
/// root has no libc6 or systemd package in its database, so dependencies are not held.
fn dpkg(root: &Path, args: &[&str]) -> Output {
    run(Command::new("dpkg")
        .arg(format!("--root={}", root.display()))
        .args([
            "--force-script-chrootless",
            "--force-depends",
            "--log=/dev/null",
        ])
        .args(args))
}

/// Every path under `root` but dpkg's own database, relative to it.
fn paths(root: &Path) -> Vec<PathBuf> {
    fn walk(dir: &Path, root: &Path, out: &mut Vec<PathBuf>) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            let relative = path.strip_prefix(root).unwrap().to_owned();
            if relative == Path::new("var/lib/dpkg") {
                continue;
            }
            let is_dir = std::fs::symlink_metadata(&path).unwrap().is_dir();
            out.push(relative);
            if is_dir {
                walk(&path, root, out);
            }
        }
    }
    let mut out = Vec::new();
    walk(root, root, &mut out);
    out.sort();
    out
}

#[test]
fn the_package_installs_enables_keeps_an_edited_config_and_purges_clean() {
    let scratch = common::fresh_dir("package", "deb");
    let deb = package(&scratch.path().join("out"));
    let arch = text(&run(Command::new("dpkg").arg("--print-architecture")));
    let name = deb.file_name().unwrap().to_string_lossy().into_owned();
    assert!(
        name.starts_with("falcon-companion_") && name.ends_with(&format!("_{}.deb", arch.trim())),
        "{name}"
    );

    let dpkg_deb = |what: &str, holds: &[&str]| {
        let shown = text(&run(Command::new("dpkg-deb").arg(what).arg(&deb)));
        for each in holds {
            assert!(
                shown.contains(each),
                "no {each:?} in dpkg-deb {what}:\n{shown}"
            );
        }
    };
    dpkg_deb(
        "--info",
        &[
            "Package: falcon-companion",
            "Depends: libc6",
            "systemd",
            "conffiles",
            "postinst",
            "prerm",
            "postrm",
        ],
    );
    dpkg_deb(
        "--contents",
        &[
            "./usr/bin/falcon-companion",
            "./usr/lib/systemd/system/falcon-companion.service",
            "./usr/lib/sysusers.d/falcon-companion.conf",
            "./usr/lib/tmpfiles.d/falcon-companion.conf",
            "./etc/falcon-companion/config.toml",
            "./usr/share/falcon-companion/firmware-params/px4-companion.params",
            "./usr/share/falcon-companion/firmware-params/ardupilot-companion.parm",
            "./usr/share/doc/falcon-companion/copyright",
            "./usr/share/doc/falcon-companion/changelog.gz",
            "./usr/share/doc/falcon-companion/README.md.gz",
            "./usr/share/doc/falcon-companion/guide/real-vehicle.md.gz",
            "./usr/share/doc/falcon-companion/guide/cli.md.gz",
            "./usr/share/man/man1/falcon-companion.1.gz",
        ],
    );
    // Debian's own judge of a package: no errors (warnings and notes are advice).
    run(Command::new("lintian")
        .args(["--fail-on", "error"])
        .arg(&deb));

    // Installed into a scratch root.
    let root = scratch.path().join("root");
    for dir in ["var/lib/dpkg/info", "var/lib/dpkg/updates", "etc"] {
        std::fs::create_dir_all(root.join(dir)).unwrap();
    }
    std::fs::write(root.join("var/lib/dpkg/status"), "").unwrap();
    let deb = deb.to_str().unwrap();
    dpkg(&root, &["-i", deb]);
    let passwd = std::fs::read_to_string(root.join("etc/passwd")).unwrap();
    assert!(passwd.contains("falcon:"), "{passwd}");
    let group = std::fs::read_to_string(root.join("etc/group")).unwrap();
    assert!(
        group
            .lines()
            .any(|l| l.starts_with("dialout:") && l.ends_with("falcon")),
        "{group}"
    );
    assert!(root.join("var/lib/falcon-companion").is_dir());
    let wants = root.join("etc/systemd/system/multi-user.target.wants/falcon-companion.service");
    assert_eq!(
        std::fs::read_link(&wants).unwrap(),
        Path::new("/usr/lib/systemd/system/falcon-companion.service"),
        "enabled on install"
    );
    // The unit as installed verifies: its ExecStart (pointed into the root) and its man
    // page exist, and systemd reads every line of it.
    let unit =
        std::fs::read_to_string(root.join("usr/lib/systemd/system/falcon-companion.service"))
            .unwrap();
    assert!(
        unit.contains(
            "ExecStart=/usr/bin/falcon-companion --config /etc/falcon-companion/config.toml serve"
        ),
        "{unit}"
    );
    let verified = scratch.path().join("falcon-companion.service");
    let binary = root.join("usr/bin/falcon-companion");
    std::fs::write(
        &verified,
        unit.replace("/usr/bin/falcon-companion", binary.to_str().unwrap()),
    )
    .unwrap();
    let verify = run(Command::new("systemd-analyze")
        .arg("verify")
        .arg(&verified)
        .env("MANPATH", root.join("usr/share/man")));
    assert!(
        verify.stderr.is_empty(),
        "{}",
        String::from_utf8_lossy(&verify.stderr)
    );
    // The packaged binary runs (stripped, it is still the command line under test).
    let version = text(&run(Command::new(&binary).arg("--version")));
    assert!(version.starts_with("falcon-companion "), "{version}");

    // An operator's edit survives a reinstall (an upgrade to the same conffile).
    let config = root.join("etc/falcon-companion/config.toml");
    let mut edited = std::fs::read_to_string(&config).unwrap();
    edited.push_str("\n# edited on the vehicle\n");
    std::fs::write(&config, &edited).unwrap();
    dpkg(&root, &["-i", deb]);
    assert_eq!(std::fs::read_to_string(&config).unwrap(), edited);

    // Removed: the program goes and the unit is masked (it cannot start, and a reinstall
    // enables it again as an administrator left it); the configuration and the recorded
    // data stay.
    dpkg(&root, &["-r", "falcon-companion"]);
    assert!(!binary.exists());
    assert_eq!(
        std::fs::read_link(root.join("etc/systemd/system/falcon-companion.service")).unwrap(),
        Path::new("/dev/null"),
        "masked on removal"
    );
    assert!(config.exists() && root.join("var/lib/falcon-companion").exists());
    // Purged: nothing of it is left but the user (Debian keeps system users).
    dpkg(&root, &["-P", "falcon-companion"]);
    let left: Vec<PathBuf> = paths(&root)
        .into_iter()
        .filter(|p| p.to_string_lossy().contains("falcon"))
        .collect();
    assert!(left.is_empty(), "left after purge: {left:?}");
    let status = std::fs::read_to_string(root.join("var/lib/dpkg/status")).unwrap();
    assert!(!status.contains("falcon-companion"), "{status}");
}

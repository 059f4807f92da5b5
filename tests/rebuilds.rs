//! Scale-out and publishing: `build --shard K/N` jobs running at once, then `assemble`, give
//! the same bytes as one `build`, also when a shard is killed and re-run; a build folder in use
//! is refused without touching what is published; scheduler indices and bad shard arguments.

mod common;

use common::{bad_input, citytile, montpellier_copy, ok, snapshot, spawn, succeed};
use std::process::{Child, Command};

fn json(path: std::path::PathBuf) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap()
}

/// Three shard processes at once, then assemble: byte-identical to a single build. Then a
/// fresh run where one shard is SIGKILLed mid-solve and re-run: still identical.
#[test]
fn shards_then_assemble_match_a_single_build() {
    let single = montpellier_copy();
    ok(single.path(), &["-q", "build", "region.toml"]);
    let want = snapshot(&single.path().join("build"));

    let dir = montpellier_copy();
    let shards: Vec<Child> = (0..3)
        .map(|k| {
            spawn(
                dir.path(),
                &["-q", "build", "region.toml", "--shard", &format!("{k}/3")],
            )
        })
        .collect();
    for mut c in shards {
        assert!(c.wait().unwrap().success());
    }
    let mut solved = 0;
    for k in 0..3 {
        let r = json(
            dir.path()
                .join(format!("build/reports/shard-{k}-of-3.json")),
        );
        assert_eq!(r["status"], "done", "{r}");
        assert!(
            r["lod"].is_null() && r["tiles"].is_null(),
            "a shard only solves: {r}"
        );
        solved += r["tiles_built"].as_u64().unwrap();
    }
    assert_eq!(solved, 6, "the shares cover the six tiles once");
    assert!(
        !dir.path().join("build/tileset.json").exists(),
        "shards publish nothing"
    );
    ok(dir.path(), &["-q", "assemble", "region.toml"]);
    let r = json(dir.path().join("build/report.json"));
    assert_eq!(
        (r["tiles_built"].as_u64(), r["tiles_reused"].as_u64()),
        (Some(0), Some(6))
    );
    common::assert_same(&snapshot(&dir.path().join("build")), &want);

    // Kill shard 1 while the shards solve, re-run it alone, assemble.
    let dir = montpellier_copy();
    let mut shards: Vec<Child> = (0..3)
        .map(|k| {
            spawn(
                dir.path(),
                &["-q", "build", "region.toml", "--shard", &format!("{k}/3")],
            )
        })
        .collect();
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let _ = shards[1].kill();
    for c in &mut shards {
        let _ = c.wait();
    }
    ok(
        dir.path(),
        &["-q", "build", "region.toml", "--shard", "1/3"],
    );
    ok(dir.path(), &["-q", "assemble", "region.toml"]);
    common::assert_same(&snapshot(&dir.path().join("build")), &want);
}

/// While another build holds the build folder, a build fails with exit 3 (resumable) and a
/// message saying so, and the published tileset stays as it was; shard indices come from the
/// schedulers' variables; bad `--shard` values are input errors.
#[test]
fn busy_folders_and_shard_arguments() {
    let dir = montpellier_copy();
    ok(dir.path(), &["-q", "build", "region.toml"]);
    let published = std::fs::read(dir.path().join("build/tileset.json")).unwrap();
    let lock = std::fs::File::open(dir.path().join("build/.lock")).unwrap();
    lock.lock_shared().unwrap(); // as a running shard holds it
    for args in [
        &["build", "region.toml"][..],
        &["assemble", "region.toml"][..],
    ] {
        let out = citytile(dir.path(), args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(3), "{args:?}: {err}");
        assert!(err.contains("another citytile"), "{err}");
    }
    // Another shard may run beside it (shards write disjoint files).
    let out = succeed(
        Command::new(env!("CARGO_BIN_EXE_citytile"))
            .args(["-q", "--json", "build", "region.toml", "--shard", "3"])
            .env("SLURM_ARRAY_TASK_ID", "3")
            .env("SLURM_ARRAY_TASK_MIN", "1")
            .current_dir(dir.path()),
    );
    let r: serde_json::Value = serde_json::from_slice(&out).unwrap();
    assert_eq!(r["command"], "build --shard 2/3");
    drop(lock);
    assert_eq!(
        std::fs::read(dir.path().join("build/tileset.json")).unwrap(),
        published
    );

    let e = bad_input(dir.path(), &["build", "region.toml", "--shard", "3/3"]);
    assert!(e.contains("0 ≤ K < N"), "{e}");
    let e = bad_input(dir.path(), &["build", "region.toml", "--shard", "4"]);
    assert!(e.contains("JOB_COMPLETION_INDEX"), "{e}");
}

/// A disk that fills up during a rebuild, and an output folder that turns read-only: exit 3
/// with an error that says what to do, the published tileset unchanged and whole; once there
/// is space again the rebuild resumes and finishes. Runs in a user and mount namespace with a
/// small tmpfs (`unshare`, no root needed).
#[test]
fn full_disk_and_read_only_output_leave_the_published_version_whole() {
    let dir = montpellier_copy();
    let bin = env!("CARGO_BIN_EXE_citytile");
    let work = dir.path().display().to_string();
    // Inside the namespace: a 320 MB tmpfs over the build folder (a build takes about 200 MB).
    let script = format!(
        r#"set -u
cd "{work}"
mkdir -p build && mount -t tmpfs -o size=320m tmpfs build || exit 90
"{bin}" -q build region.toml || exit 91
cp build/tileset.json tileset.before
printf '\n[mesh]\npoint_weight = 4.0\n' >> region.toml
avail=$(df --output=avail -k build | tail -1)
dd if=/dev/zero of=build/filler bs=1k count=$((avail - 8192)) 2>/dev/null
"{bin}" -q build region.toml 2> full.err; echo "full=$?" > codes
rm build/filler
mount -o remount,ro build
"{bin}" -q build region.toml 2> ro.err; echo "ro=$?" >> codes
cmp -s build/tileset.json tileset.before; echo "same_failed=$?" >> codes
for f in $(grep -o 'tiles/[^"]*\.glb' tileset.before); do test -s "build/$f" || echo "missing=$f" >> codes; done
mount -o remount,rw build
"{bin}" -q build region.toml 2> again.err; echo "again=$?" >> codes
cmp -s build/tileset.json tileset.before; echo "same_after=$?" >> codes
for f in $(grep -o 'tiles/[^"]*\.glb' tileset.before); do test -s "build/$f" || echo "missing=$f" >> codes; done
cp build/tileset.json tileset.after
"#
    );
    let out = std::process::Command::new("unshare")
        .args(["-rm", "sh", "-c", &script])
        .output()
        .expect("unshare (util-linux) runs");
    assert!(
        out.status.success(),
        "namespace script failed ({:?}): {}",
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
    let codes = std::fs::read_to_string(dir.path().join("codes")).unwrap();
    let full = std::fs::read_to_string(dir.path().join("full.err")).unwrap();
    let ro = std::fs::read_to_string(dir.path().join("ro.err")).unwrap();
    assert!(codes.contains("full=3"), "{codes}\n{full}");
    assert!(
        full.contains("No space left on device") && full.contains("free space"),
        "{full}"
    );
    assert!(codes.contains("ro=3"), "{codes}\n{ro}");
    assert!(
        ro.contains("Read-only file system") && ro.contains("writable"),
        "{ro}"
    );
    assert!(!full.contains("panicked") && !ro.contains("panicked"));
    assert!(
        codes.contains("same_failed=0"),
        "a failed build changed tileset.json: {codes}"
    );
    // The resumed build finished and published the new settings' version; every GLB the old
    // version named was there through both failures.
    assert!(codes.contains("again=0"), "{codes}");
    assert!(
        codes.contains("same_after=1"),
        "the rebuild published: {codes}"
    );
    assert!(!codes.contains("missing="), "{codes}");
}

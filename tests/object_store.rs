//! Sources and output on object storage, against a real S3-compatible server process (moto,
//! installed by `tools/setup.sh --tests` into tools/data/venv): a build that reads its LAZ files
//! from `s3://` and publishes to `s3://` mirrors exactly the local publish (same bytes as a
//! build from local files), a no-change rebuild downloads and uploads no GLB, and a rebuild
//! after a source is removed uploads only the new GLBs and keeps the old version's.

mod common;

use common::{fixtures, montpellier_copy, ok, succeed};
use std::path::{Path, PathBuf};
use std::process::{Child, Command};

fn venv() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/data/venv/bin")
}

/// moto's S3 server on a free port, stopped on drop.
struct Moto {
    child: Child,
    url: String,
}

impl Drop for Moto {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn start_moto() -> Moto {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let child = Command::new(venv().join("moto_server"))
        .args(["-H", "127.0.0.1", "-p", &port.to_string()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("moto_server (run tools/setup.sh --tests)");
    let moto = Moto {
        child,
        url: format!("http://127.0.0.1:{port}"),
    };
    for _ in 0..200 {
        if std::net::TcpStream::connect(("127.0.0.1", port)).is_ok() {
            return moto;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    panic!("moto_server did not start on port {port}");
}

/// Runs Python (boto3) against the server; returns stdout.
fn s3py(moto: &Moto, code: &str) -> String {
    let prelude = format!(
        "import boto3, hashlib, json, os, sys\ns3 = boto3.client('s3', endpoint_url='{}', aws_access_key_id='k', aws_secret_access_key='s', region_name='us-east-1')\n",
        moto.url
    );
    let out =
        succeed(Command::new(venv().join("python")).args(["-c", &format!("{prelude}{code}")]));
    String::from_utf8(out).unwrap()
}

fn citytile_s3(moto: &Moto, dir: &Path) -> serde_json::Value {
    let out = succeed(
        Command::new(env!("CARGO_BIN_EXE_citytile"))
            .args(["--json", "-q", "build", "region.toml"])
            .env("AWS_ENDPOINT", &moto.url)
            .env("AWS_ALLOW_HTTP", "true")
            .env("AWS_ACCESS_KEY_ID", "k")
            .env("AWS_SECRET_ACCESS_KEY", "s")
            .env("AWS_REGION", "us-east-1")
            .current_dir(dir),
    );
    serde_json::from_slice(&out).unwrap()
}

/// `{key: blake3 hex}` of every object under `out/` in the bucket, and of the local files.
fn remote_digests(moto: &Moto) -> std::collections::BTreeMap<String, String> {
    let text = s3py(
        moto,
        "r = {}\nfor page in s3.get_paginator('list_objects_v2').paginate(Bucket='city', Prefix='out/'):\n    for o in page.get('Contents', []):\n        r[o['Key'][4:]] = hashlib.sha256(s3.get_object(Bucket='city', Key=o['Key'])['Body'].read()).hexdigest()\nprint(json.dumps(r))",
    );
    serde_json::from_str(&text).unwrap()
}

fn sha256_file(p: &Path) -> String {
    let out = Command::new("sha256sum").arg(p).output().unwrap();
    String::from_utf8(out.stdout).unwrap()[..64].to_string()
}

#[test]
fn sources_from_and_output_to_s3() {
    let moto = start_moto();
    let data = fixtures().join("montpellier/data");
    s3py(
        &moto,
        &format!(
            "s3.create_bucket(Bucket='city')\nfor f in sorted(os.listdir('{0}')):\n    s3.upload_file(os.path.join('{0}', f), 'city', 'lidar/' + f)",
            data.display()
        ),
    );
    // The reference: the same data from local files.
    let local = montpellier_copy();
    ok(local.path(), &["-q", "build", "region.toml"]);

    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(fixtures().join("montpellier/region.toml")).unwrap();
    assert!(text.contains("path = \"data/*.laz\""));
    let text = text.replace("path = \"data/*.laz\"", "path = \"s3://city/lidar/*.laz\"");
    let text = text.replace("[output]\n", "[output]\npublish = \"s3://city/out\"\n");
    assert!(text.contains("publish"));
    std::fs::write(dir.path().join("region.toml"), &text).unwrap();

    let v = citytile_s3(&moto, dir.path());
    assert_eq!(v["ingest"]["points_read"], 405_937);
    let m = &v["mirror"];
    let glbs = v["tiles"]["glb_files"].as_u64().unwrap();
    assert_eq!(m["kept"].as_u64(), Some(0), "{m}");
    // GLBs, the version file, the glTF index, tileset.json and published.json.
    assert_eq!(m["uploaded"].as_u64(), Some(glbs + 4), "{m}");
    let remote = remote_digests(&moto);
    let reference = local.path().join("build");
    for rel in ["tileset.json", "gltf/index.json", "published.json"] {
        assert_eq!(
            remote.get(rel),
            Some(&sha256_file(&reference.join(rel))),
            "{rel} differs from a build of local files"
        );
    }
    let t: serde_json::Value =
        serde_json::from_slice(&std::fs::read(reference.join("tileset.json")).unwrap()).unwrap();
    let mut uris = Vec::new();
    citytile::stages::publish::content_uris(&t["root"], &mut uris);
    assert_eq!(uris.len() as u64, glbs);
    for u in &uris {
        assert_eq!(remote.get(u), Some(&sha256_file(&reference.join(u))), "{u}");
    }

    // Nothing changed: no download (the cache holds the objects), no GLB uploaded.
    let v = citytile_s3(&moto, dir.path());
    assert_eq!(v["ingest"]["up_to_date"], true, "{}", v["ingest"]);
    assert_eq!(
        (
            v["mirror"]["uploaded"].as_u64(),
            v["mirror"]["kept"].as_u64()
        ),
        (Some(4), Some(glbs)),
        "{}",
        v["mirror"]
    );

    // One source removed from the bucket: new GLBs go up, the old version's stay.
    s3py(
        &moto,
        "s3.delete_object(Bucket='city', Key='lidar/test_data_77060_627760_LA93_IGN69.laz')",
    );
    let v = citytile_s3(&moto, dir.path());
    assert!(v["mesh"]["meshed"].as_u64().unwrap() >= 1, "{}", v["mesh"]);
    let written = v["tiles"]["glb_written"].as_u64().unwrap();
    assert!(written >= 1);
    assert_eq!(
        v["mirror"]["uploaded"].as_u64(),
        Some(written + 5),
        "new GLBs, two version files, index, tileset, record: {}",
        v["mirror"]
    );
    let after = remote_digests(&moto);
    for u in &uris {
        assert!(after.contains_key(u), "{u} of the old version was deleted");
    }
    assert_ne!(after["tileset.json"], remote["tileset.json"]);
    assert_eq!(
        after["tileset.json"],
        sha256_file(&dir.path().join("build/tileset.json"))
    );
}

//! Sources and published output on object storage (`s3://`, `gs://`, `az://`, `file://`), through
//! the `object_store` crate, whose clients retry failed requests with backoff.
//!
//! Sources: a `[[sources]] path` that is a URL (the last part may be a glob) is listed and each
//! object downloaded into `<build>/cache/sources/` — the chunk store needs files it can memory-map.
//! An object is downloaded again only when its size or ETag changed (`<file>.meta`).
//!
//! Output: with `[output] publish = URL`, a finished local publish is mirrored in the same order
//! that makes it atomic locally: the GLBs the bucket lacks (multipart above 8 MiB), then
//! `versions/<v>.json` and `gltf/index.json`, then `tileset.json` (one PUT: readers see the old
//! object or the new one), then `published.json`; and last, the GLBs and version files that local
//! retention pruned are deleted.
//!
//! Credentials and endpoints come from the environment, as each cloud's tools expect
//! (`AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`, `AWS_REGION`, `AWS_ENDPOINT`, `AWS_ALLOW_HTTP`;
//! `GOOGLE_SERVICE_ACCOUNT`; `AZURE_STORAGE_ACCOUNT_NAME`, `AZURE_STORAGE_ACCOUNT_KEY`, …).

use crate::error::{Error, Io, Result};
use futures::TryStreamExt;
use object_store::path::Path as ObjPath;
use object_store::{ObjectStore, PutPayload, WriteMultipart};
use std::collections::BTreeSet;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Whether `s` names an object store location rather than a local path.
pub fn is_url(s: &str) -> bool {
    ["s3://", "gs://", "az://", "azure://", "abfs://", "file://"]
        .iter()
        .any(|p| s.starts_with(p))
}

/// An object store location: the store and the key prefix in it.
pub struct Remote {
    url: String,
    store: Arc<dyn ObjectStore>,
    prefix: ObjPath,
    rt: tokio::runtime::Runtime,
}

impl Remote {
    /// Opens `url` (`scheme://bucket/prefix`), with credentials from the environment.
    pub fn open(url: &str) -> Result<Remote> {
        let bad = |e: &dyn std::fmt::Display| {
            Error::Input(format!(
                "{url}: cannot open this object store location: {e}; give s3://, gs://, az:// or file:// with the credentials in the environment"
            ))
        };
        let parsed = url::Url::parse(url).map_err(|e| bad(&e))?;
        let store: Arc<dyn ObjectStore> = match parsed.scheme() {
            "s3" => Arc::new(
                object_store::aws::AmazonS3Builder::from_env()
                    .with_url(url)
                    .build()
                    .map_err(|e| bad(&e))?,
            ),
            "gs" => Arc::new(
                object_store::gcp::GoogleCloudStorageBuilder::from_env()
                    .with_url(url)
                    .build()
                    .map_err(|e| bad(&e))?,
            ),
            "az" | "azure" | "abfs" => Arc::new(
                object_store::azure::MicrosoftAzureBuilder::from_env()
                    .with_url(url)
                    .build()
                    .map_err(|e| bad(&e))?,
            ),
            "file" => Arc::new(object_store::local::LocalFileSystem::new()),
            other => return Err(bad(&format!("unknown scheme `{other}`"))),
        };
        // For file:// the key is the absolute path, which the local store roots at `/`.
        let key = parsed.path().trim_start_matches('/').to_string();
        let prefix = ObjPath::parse(key.trim_end_matches('/')).map_err(|e| bad(&e))?;
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .map_err(|e| Error::Internal(format!("async runtime: {e}")))?;
        Ok(Remote {
            url: url.trim_end_matches('/').to_string(),
            store,
            prefix,
            rt,
        })
    }

    fn key(&self, rel: &str) -> ObjPath {
        let mut k = self.prefix.clone();
        for part in rel.split('/').filter(|p| !p.is_empty()) {
            k = k.child(part);
        }
        k
    }

    fn err(&self, what: &str, rel: &str, e: object_store::Error) -> Error {
        let msg = format!("{}/{rel}: cannot {what}: {e}", self.url);
        match e {
            object_store::Error::NotFound { .. } => Error::Input(msg),
            _ => Error::Resumable(format!(
                "{msg}; the request was retried; check the network and credentials and run again"
            )),
        }
    }

    /// Names (relative to the prefix) of the objects below `rel`.
    fn list(&self, rel: &str) -> Result<Vec<(String, u64, Option<String>)>> {
        let base = self.key(rel);
        let items: Vec<object_store::ObjectMeta> = self
            .rt
            .block_on(self.store.list(Some(&base)).try_collect())
            .map_err(|e| self.err("list", rel, e))?;
        let strip = self.prefix.as_ref().len();
        let mut out: Vec<_> = items
            .into_iter()
            .map(|m| {
                let full = m.location.as_ref();
                let name = full[strip.min(full.len())..]
                    .trim_start_matches('/')
                    .to_string();
                (name, m.size, m.e_tag)
            })
            .collect();
        out.sort();
        Ok(out)
    }

    /// Uploads the local file `from` as `rel`: one PUT, or a multipart upload above 8 MiB.
    fn upload(&self, from: &Path, rel: &str) -> Result<()> {
        let bytes = std::fs::read(from).map_err(|e| Error::io(Io::Read, from, e))?;
        let key = self.key(rel);
        self.rt
            .block_on(async {
                if bytes.len() <= 8 << 20 {
                    self.store
                        .put(&key, PutPayload::from(bytes))
                        .await
                        .map(|_| ())
                } else {
                    let upload = self.store.put_multipart(&key).await?;
                    let mut w = WriteMultipart::new_with_chunk_size(upload, 8 << 20);
                    w.write(&bytes);
                    w.finish().await.map(|_| ())
                }
            })
            .map_err(|e| self.err("upload", rel, e))
    }

    fn delete(&self, rel: &str) -> Result<()> {
        self.rt
            .block_on(self.store.delete(&self.key(rel)))
            .map_err(|e| self.err("delete", rel, e))
    }
}

/// The local files for a source URL: the objects it names (its last part may be a glob),
/// downloaded into `cache` when new or changed. Sorted by key.
pub fn fetch_sources(url: &str, cache: &Path) -> Result<Vec<PathBuf>> {
    let (dir, name) = url.rsplit_once('/').unwrap_or((url, ""));
    let is_glob = name.contains(['*', '?', '[']);
    let remote = Remote::open(if is_glob { dir } else { url })?;
    let pattern =
        glob::Pattern::new(name).map_err(|e| Error::Input(format!("{url}: bad glob: {e}")))?;
    let objects: Vec<(String, u64, Option<String>)> = if is_glob {
        remote
            .list("")?
            .into_iter()
            .filter(|(n, _, _)| !n.contains('/') && pattern.matches(n))
            .collect()
    } else {
        let meta = remote
            .rt
            .block_on(remote.store.head(&remote.prefix))
            .map_err(|e| remote.err("read", "", e))?;
        vec![(String::new(), meta.size, meta.e_tag)]
    };
    if objects.is_empty() {
        return Err(Error::Input(format!("{url}: matches no object")));
    }
    // cache/<scheme>/<bucket>/<folder of the objects>/
    let bucket_dir = cache.join(dir.replacen("://", "/", 1));
    std::fs::create_dir_all(&bucket_dir).map_err(|e| Error::io(Io::Create, &bucket_dir, e))?;
    let mut out = Vec::new();
    for (rel, size, etag) in objects {
        let file_name = if rel.is_empty() {
            name.to_string()
        } else {
            rel.clone()
        };
        let local = bucket_dir.join(&file_name);
        let meta_path = bucket_dir.join(format!("{file_name}.meta"));
        let want = format!("{size} {etag:?}");
        let fresh = std::fs::read_to_string(&meta_path).is_ok_and(|m| m == want)
            && std::fs::metadata(&local).is_ok_and(|m| m.len() == size);
        if !fresh {
            tracing::info!("downloading {dir}/{file_name} ({size} bytes)");
            let key = if rel.is_empty() {
                remote.prefix.clone()
            } else {
                remote.key(&rel)
            };
            let mut f = tiling::atomic::AtomicFile::create(&local)
                .map_err(|e| Error::io(Io::Write, &local, e))?;
            remote
                .rt
                .block_on(async {
                    let mut stream = remote.store.get(&key).await?.into_stream();
                    while let Some(chunk) = stream.try_next().await? {
                        f.write_all(&chunk)
                            .map_err(|e| object_store::Error::Generic {
                                store: "local cache",
                                source: Box::new(e),
                            })?;
                    }
                    Ok::<(), object_store::Error>(())
                })
                .map_err(|e| remote.err("download", &rel, e))?;
            f.commit().map_err(|e| Error::io(Io::Write, &local, e))?;
            tiling::atomic::write_atomic(&meta_path, want.as_bytes())
                .map_err(|e| Error::io(Io::Write, &meta_path, e))?;
        }
        out.push(local);
    }
    Ok(out)
}

/// What mirroring a publish did.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct MirrorSummary {
    /// The URL.
    pub url: String,
    /// Objects uploaded.
    pub uploaded: usize,
    /// GLBs already there.
    pub kept: usize,
    /// Objects deleted (pruned locally).
    pub deleted: usize,
}

/// Mirrors the published output of the build folder `out` to `url` (see the module docs).
pub fn mirror(out: &Path, url: &str) -> Result<MirrorSummary> {
    let remote = Remote::open(url)?;
    let local_names = |sub: &str, ext: &str| -> Result<BTreeSet<String>> {
        let d = out.join(sub);
        let mut s = BTreeSet::new();
        for e in std::fs::read_dir(&d)
            .map_err(|e| Error::io(Io::List, &d, e))?
            .flatten()
        {
            let n = e.file_name().to_string_lossy().into_owned();
            if n.ends_with(ext) && !n.starts_with('.') {
                s.insert(n);
            }
        }
        Ok(s)
    };
    let glbs = local_names("tiles", ".glb")?;
    let versions = local_names("versions", ".json")?;
    let there: BTreeSet<String> = remote.list("")?.into_iter().map(|o| o.0).collect();
    let mut summary = MirrorSummary {
        url: url.to_string(),
        ..Default::default()
    };
    for g in &glbs {
        let rel = format!("tiles/{g}");
        if there.contains(&rel) {
            summary.kept += 1;
        } else {
            remote.upload(&out.join(&rel), &rel)?;
            summary.uploaded += 1;
        }
    }
    for rel in versions.iter().map(|v| format!("versions/{v}")).chain([
        "gltf/index.json".to_string(),
        "tileset.json".into(),
        "published.json".into(),
    ]) {
        remote.upload(&out.join(&rel), &rel)?;
        summary.uploaded += 1;
    }
    for rel in &there {
        let stale = match rel.split_once('/') {
            Some(("tiles", n)) => n.ends_with(".glb") && !glbs.contains(n),
            Some(("versions", n)) => n.ends_with(".json") && !versions.contains(n),
            _ => false,
        };
        if stale {
            remote.delete(rel)?;
            summary.deleted += 1;
        }
    }
    Ok(summary)
}

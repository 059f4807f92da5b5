//! `citytile serve DIR`: a small HTTP server for a build, so CesiumJS, Cesium for Unity or any
//! 3D Tiles client can stream it, with a bundled viewer page at `/`.
//!
//! - Content types for what a build holds (`.json`, `.glb`, `.ply`) and what CesiumJS needs.
//! - CORS (`Access-Control-Allow-Origin: *`), so a client on another origin can load tiles.
//! - Caching: `tileset.json` is revalidated on every load (`no-cache` plus an `ETag`), so a
//!   nightly rebuild is seen at once; content is cacheable for a day, and CesiumJS adds the
//!   tileset's `tilesetVersion` to content URLs, which busts it after a rebuild.
//! - Paths are resolved inside DIR only: `..`, absolute paths and symlinks leading out are
//!   refused (403).
//! - `/` is the viewer (CesiumJS from `/cesium/`, no ion token, no imagery, no internet);
//!   `/cesium/` maps to CesiumJS's `Build/Cesium` folder (`--cesium`, `$CITYTILE_CESIUM`, or the
//!   `tools/web` install next to the binary's source tree).

use crate::error::{Error, Io, Result};
use std::io::Read;
use std::path::{Component, Path, PathBuf};
use tiny_http::{Header, Method, Response, Server, StatusCode};

/// The viewer page served at `/`.
pub const VIEWER_HTML: &str = include_str!("viewer.html");

/// Where to serve from.
#[derive(Clone, Debug)]
pub struct ServeOptions {
    /// The build folder (holds `tileset.json`).
    pub dir: PathBuf,
    /// Address to bind.
    pub bind: String,
    /// Port (0: any free port).
    pub port: u16,
    /// CesiumJS `Build/Cesium` folder, if found.
    pub cesium: Option<PathBuf>,
}

/// A running server: its address and the handle to stop it.
pub struct Running {
    /// `http://bind:port/`.
    pub url: String,
    server: std::sync::Arc<Server>,
}

impl Running {
    /// Stops accepting requests.
    pub fn stop(&self) {
        self.server.unblock();
    }
}

/// Finds CesiumJS's `Build/Cesium` folder: `explicit`, `$CITYTILE_CESIUM`, then the repository's
/// `tools/web/node_modules/cesium` (as `tools/setup.sh --tests` installs it).
pub fn find_cesium(explicit: Option<&Path>) -> Option<PathBuf> {
    let mut candidates: Vec<PathBuf> = Vec::new();
    if let Some(p) = explicit {
        candidates.push(p.to_path_buf());
    }
    if let Some(p) = std::env::var_os("CITYTILE_CESIUM") {
        candidates.push(PathBuf::from(p));
    }
    candidates.push(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/web/node_modules/cesium/Build/Cesium"),
    );
    candidates.push(PathBuf::from("tools/web/node_modules/cesium/Build/Cesium"));
    candidates
        .into_iter()
        .find(|p| p.join("Cesium.js").is_file())
}

/// Starts serving on a background thread pool; returns at once.
pub fn start(opts: &ServeOptions) -> Result<Running> {
    let dir = opts
        .dir
        .canonicalize()
        .map_err(|e| Error::io(Io::Open, &opts.dir, e))?;
    if !dir.join("tileset.json").is_file() {
        return Err(Error::input(
            &opts.dir,
            "no tileset.json here; give the build folder of `citytile build` (its [output] dir)",
        ));
    }
    let server = Server::http((opts.bind.as_str(), opts.port)).map_err(|e| {
        Error::Resumable(format!(
            "cannot listen on {}:{}: {e}; pick another --port or --bind",
            opts.bind, opts.port
        ))
    })?;
    let port = server
        .server_addr()
        .to_ip()
        .map(|a| a.port())
        .unwrap_or(opts.port);
    let server = std::sync::Arc::new(server);
    let cesium = opts.cesium.as_ref().and_then(|c| c.canonicalize().ok());
    for _ in 0..4 {
        let server = server.clone();
        let dir = dir.clone();
        let cesium = cesium.clone();
        std::thread::spawn(move || {
            for req in server.incoming_requests() {
                let resp = respond(&dir, cesium.as_deref(), &req);
                let _ = req.respond(resp);
            }
        });
    }
    Ok(Running {
        url: format!("http://{}:{port}/", opts.bind),
        server,
    })
}

fn header(k: &str, v: &str) -> Header {
    Header::from_bytes(k.as_bytes(), v.as_bytes()).expect("valid header")
}

fn text(code: u16, msg: &str) -> Response<std::io::Cursor<Vec<u8>>> {
    Response::from_data(msg.as_bytes().to_vec())
        .with_status_code(StatusCode(code))
        .with_header(header("Content-Type", "text/plain; charset=utf-8"))
        .with_header(header("Access-Control-Allow-Origin", "*"))
}

/// The content type for a file name.
pub fn content_type(path: &Path) -> &'static str {
    match path.extension().and_then(|e| e.to_str()).unwrap_or("") {
        "json" => "application/json",
        "glb" => "model/gltf-binary",
        "gltf" => "model/gltf+json",
        "b3dm" | "i3dm" | "pnts" | "cmpt" | "subtree" | "ply" | "bin" => "application/octet-stream",
        "html" => "text/html; charset=utf-8",
        "js" | "mjs" => "text/javascript; charset=utf-8",
        "css" => "text/css; charset=utf-8",
        "png" => "image/png",
        "jpg" | "jpeg" => "image/jpeg",
        "svg" => "image/svg+xml",
        "wasm" => "application/wasm",
        "ktx2" => "image/ktx2",
        "xml" => "application/xml",
        _ => "application/octet-stream",
    }
}

/// Resolves a URL path under `root`, refusing anything that leaves it.
pub fn resolve(root: &Path, url_path: &str) -> Option<PathBuf> {
    let decoded = percent_decode(url_path)?;
    let mut p = root.to_path_buf();
    for c in Path::new(decoded.trim_start_matches('/')).components() {
        match c {
            Component::Normal(s) => p.push(s),
            Component::CurDir => {}
            _ => return None,
        }
    }
    let real = p.canonicalize().ok()?;
    real.starts_with(root).then_some(real)
}

fn percent_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let h = std::str::from_utf8(b.get(i + 1..i + 3)?).ok()?;
            out.push(u8::from_str_radix(h, 16).ok()?);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    let s = String::from_utf8(out).ok()?;
    (!s.contains('\0')).then_some(s)
}

fn respond(
    dir: &Path,
    cesium: Option<&Path>,
    req: &tiny_http::Request,
) -> Response<std::io::Cursor<Vec<u8>>> {
    let (path, _query) = req.url().split_once('?').unwrap_or((req.url(), ""));
    if *req.method() == Method::Options {
        return text(204, "")
            .with_header(header("Access-Control-Allow-Methods", "GET, HEAD, OPTIONS"))
            .with_header(header("Access-Control-Allow-Headers", "*"));
    }
    if !matches!(req.method(), Method::Get | Method::Head) {
        return text(405, "only GET and HEAD");
    }
    if path == "/" || path == "/index.html" {
        return Response::from_data(VIEWER_HTML.as_bytes().to_vec())
            .with_header(header("Content-Type", "text/html; charset=utf-8"))
            .with_header(header("Cache-Control", "no-cache"));
    }
    let (root, rest) = match (path.strip_prefix("/cesium/"), cesium) {
        (Some(rest), Some(c)) => (c, rest),
        (Some(_), None) => {
            return text(
                404,
                "CesiumJS is not installed: run `bash tools/setup.sh --tests` or pass --cesium DIR (CesiumJS's Build/Cesium folder)",
            )
        }
        (None, _) => (dir, path),
    };
    let Some(file) = resolve(root, rest) else {
        let leaves = percent_decode(rest).is_none_or(|d| {
            Path::new(d.trim_start_matches('/'))
                .components()
                .any(|c| !matches!(c, Component::Normal(_) | Component::CurDir))
        });
        return if leaves {
            text(403, "outside the served folder")
        } else {
            text(404, "not found")
        };
    };
    if !file.is_file() {
        return text(404, "not found");
    }
    let meta = match std::fs::metadata(&file) {
        Ok(m) => m,
        Err(_) => return text(404, "not found"),
    };
    let mtime = meta
        .modified()
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_nanos());
    let etag = format!("\"{:x}-{:x}\"", meta.len(), mtime);
    let cache = if file.file_name().is_some_and(|n| n == "tileset.json") {
        "no-cache"
    } else {
        "public, max-age=86400"
    };
    let not_modified = req
        .headers()
        .iter()
        .any(|h| h.field.equiv("If-None-Match") && h.value.as_str() == etag);
    let base = |r: Response<std::io::Cursor<Vec<u8>>>| {
        r.with_header(header("Content-Type", content_type(&file)))
            .with_header(header("Access-Control-Allow-Origin", "*"))
            .with_header(header("Cache-Control", cache))
            .with_header(header("ETag", &etag))
    };
    if not_modified {
        return base(Response::from_data(Vec::new()).with_status_code(StatusCode(304)));
    }
    let mut body = Vec::with_capacity(meta.len() as usize);
    if std::fs::File::open(&file)
        .and_then(|mut f| f.read_to_end(&mut body))
        .is_err()
    {
        return text(500, "read failed");
    }
    // A Content-Length rather than chunks: clients show progress and can cache it.
    base(Response::from_data(body).with_chunked_threshold(usize::MAX))
}

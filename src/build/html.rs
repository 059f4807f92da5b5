//! `report.html`: the build's `report.json` for people — status, stage times, per tile points,
//! faces, accuracy, holes and solve time, and the tiles skipped with the reason.

use super::report::BuildReport;

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The page for `report` of the region `name`.
pub fn html(name: &str, r: &BuildReport) -> String {
    let mut h = format!(
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>citytile {0}: {1}</title>\n\
         <style>body{{font:14px sans-serif;margin:2em}}table{{border-collapse:collapse;margin:1em 0}}\
         td,th{{border:1px solid #bbb;padding:3px 8px;text-align:right}}th{{background:#eee}}\
         td:first-child,th:first-child{{text-align:left}}.failed{{color:#b00}}</style>\n\
         </head><body>\n<h1>{1}: {0} {2}</h1>\n",
        esc(&r.command),
        esc(name),
        if r.status == "done" {
            "done".to_string()
        } else {
            "<span class=\"failed\">failed</span>".to_string()
        }
    );
    if let Some(e) = &r.error {
        h.push_str(&format!("<p class=\"failed\">{}</p>\n", esc(e)));
    }
    let peak = r.peak_rss_bytes.map_or("–".into(), |b| {
        format!("{:.2} GiB", b as f64 / (1u64 << 30) as f64)
    });
    h.push_str(&format!(
        "<p>{:.1} s in all, peak memory {peak}; tiles solved {}, reused {}, failed {}.</p>\n",
        r.seconds,
        r.tiles_built,
        r.tiles_reused,
        r.tiles_failed.len()
    ));
    h.push_str("<table><tr><th>Stage</th><th>Time (s)</th><th>What</th></tr>\n");
    let mut row = |stage: &str, s: f64, what: String| {
        h.push_str(&format!(
            "<tr><td>{stage}</td><td>{s:.2}</td><td style=\"text-align:left\">{}</td></tr>\n",
            esc(&what)
        ));
    };
    if let Some(i) = &r.ingest {
        row(
            "ingest",
            i.seconds,
            format!(
                "{} points read, {} stored in {} tiles ({} chunks written)",
                i.points_read, i.points_stored, i.tiles, i.chunks_written
            ),
        );
    }
    if let Some(m) = &r.mesh {
        row(
            "solve",
            m.solve_seconds,
            format!(
                "{} tiles solved, {} reused, {} empty; cell {} m",
                m.meshed, m.reused, m.empty, m.cell_size
            ),
        );
        row(
            "stitch",
            m.stitch_seconds,
            format!("{} tiles stitched, {} faces", m.stitched, m.faces),
        );
    }
    if let Some(q) = &r.quality {
        row(
            "quality",
            q.seconds,
            format!(
                "{} tiles measured, {} reused; cloud→mesh mean {:.4} m σ {:.4} m; {} holes, {} non-manifold edges",
                q.measured, q.reused, q.c2m_mean, q.c2m_std, q.holes, q.non_manifold_edges
            ),
        );
    }
    if let Some(l) = &r.lod {
        row(
            "LOD",
            l.seconds,
            format!(
                "leaves {} → {} faces (largest deviation {:.3} m); {} levels, {} nodes built, {} reused; root error {:.2} m",
                l.leaf_faces[0], l.leaf_faces[1], l.leaf_error, l.levels, l.built, l.reused, l.root_error
            ),
        );
    }
    if let Some(t) = r.tiles.as_ref().map(|t| &t.written) {
        row(
            "3D Tiles",
            t.seconds,
            format!(
                "{} GLB files ({} written, {} bytes), version {}",
                t.glb_files, t.glb_written, t.glb_bytes, t.tileset_version
            ),
        );
    }
    h.push_str("</table>\n");
    if !r.skipped.is_empty() {
        h.push_str("<h2>Skipped tiles</h2>\n<table><tr><th>Tile</th><th>Why</th></tr>\n");
        for s in &r.skipped {
            h.push_str(&format!(
                "<tr><td>{}</td><td style=\"text-align:left\">{}</td></tr>\n",
                esc(&s.key),
                esc(&s.reason)
            ));
        }
        h.push_str("</table>\n");
    }
    if let Some(q) = &r.quality {
        let times = r.mesh.as_ref().map(|m| &m.tile_seconds);
        h.push_str(&format!(
            "<h2>Tiles</h2>\n<p>Cloud → mesh distance of each tile's core points to its stitched \
             mesh (a sample of at most {} per tile; <code>citytile eval region.toml</code> measures \
             all, both ways). Solve time for tiles solved by this run.</p>\n\
             <table><tr><th>Tile</th><th>Points</th><th>Faces</th><th>μ (m)</th><th>σ (m)</th>\
             <th>p95 (m)</th><th>max (m)</th><th>Holes</th><th>Non-manifold edges</th><th>Solve (s)</th></tr>\n",
            crate::stages::quality::SAMPLE
        ));
        for t in &q.tiles {
            let secs = times
                .and_then(|m| m.get(&t.key))
                .map_or("reused".into(), |s| format!("{s:.2}"));
            h.push_str(&format!(
                "<tr><td>{}</td><td>{}</td><td>{}</td><td>{:.4}</td><td>{:.4}</td><td>{:.4}</td>\
                 <td>{:.3}</td><td>{}</td><td>{}</td><td>{secs}</td></tr>\n",
                esc(&t.key),
                t.points,
                t.faces,
                t.c2m_mean,
                t.c2m_std,
                t.c2m_p95,
                t.c2m_max,
                t.holes,
                t.non_manifold_edges
            ));
        }
        h.push_str("</table>\n");
    }
    h.push_str("</body></html>\n");
    h
}

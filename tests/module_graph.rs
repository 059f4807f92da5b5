//! The crate's modules import each other without a cycle: stages read what earlier stages
//! wrote through `build_dir`, no stage imports another, and algorithms import no stage (issue:
//! one look shows the pipeline). Each source file is a module; an import of a module's own
//! ancestor is left out, and so are tests.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Every `.rs` file under `dir`.
fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            sources(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The module path of a source file (`src/texture/views.rs` → `texture::views`,
/// `src/stages/lod/mod.rs` → `stages::lod`); `None` for the crate roots.
fn module_of(src: &Path, file: &Path) -> Option<String> {
    let rel = file.strip_prefix(src).ok()?.with_extension("");
    let mut parts: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    if parts.last().is_some_and(|p| p == "mod") {
        parts.pop();
    }
    if parts == ["lib"] || parts == ["main"] || parts.is_empty() {
        return None;
    }
    Some(parts.join("::"))
}

/// The code of a file before its tests, without `//` comments (doc links name modules they
/// do not import).
fn code(text: &str) -> String {
    let text = text.split("#[cfg(test)]").next().unwrap_or("");
    text.lines()
        .map(|l| l.split("//").next().unwrap_or(""))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The paths `text` names after `prefix` (`crate::a::b`, `super::c`), braces expanded one
/// level (`crate::{a, b::c}`).
fn paths_after(text: &str, prefix: &str) -> Vec<String> {
    let mut out = Vec::new();
    let ident = |c: char| c.is_ascii_alphanumeric() || c == '_' || c == ':';
    let mut rest = text;
    while let Some(i) = rest.find(prefix) {
        let before = rest[..i].chars().last();
        rest = &rest[i + prefix.len()..];
        if before.is_some_and(|c| c.is_ascii_alphanumeric() || c == '_') {
            continue;
        }
        if let Some(group) = rest.strip_prefix('{') {
            let end = group.find('}').unwrap_or(group.len());
            out.extend(
                group[..end]
                    .split(',')
                    .map(|s| s.trim().to_string())
                    .filter(|s| !s.is_empty()),
            );
        } else {
            let end = rest.find(|c: char| !ident(c)).unwrap_or(rest.len());
            let p = rest[..end].trim_end_matches("::");
            // `crate::a::{b, c}`: the part before the brace names a module.
            out.push(p.to_string());
        }
    }
    out
}

/// The longest known module `path` starts with.
fn resolve(modules: &BTreeSet<String>, path: &str) -> Option<String> {
    let parts: Vec<&str> = path.split("::").collect();
    (1..=parts.len())
        .rev()
        .map(|n| parts[..n].join("::"))
        .find(|m| modules.contains(m))
}

/// Strongly connected components of more than one module (Tarjan).
fn cycles(graph: &BTreeMap<String, BTreeSet<String>>) -> Vec<Vec<String>> {
    struct T<'a> {
        g: &'a BTreeMap<String, BTreeSet<String>>,
        index: BTreeMap<&'a str, usize>,
        low: BTreeMap<&'a str, usize>,
        stack: Vec<&'a str>,
        on: BTreeSet<&'a str>,
        out: Vec<Vec<String>>,
    }
    fn visit<'a>(t: &mut T<'a>, v: &'a str) {
        let n = t.index.len();
        t.index.insert(v, n);
        t.low.insert(v, n);
        t.stack.push(v);
        t.on.insert(v);
        let g = t.g;
        for w in g.get(v).into_iter().flatten() {
            let w = w.as_str();
            if !t.index.contains_key(w) {
                visit(t, w);
                let lw = t.low[w];
                let lv = t.low.get_mut(v).unwrap();
                *lv = (*lv).min(lw);
            } else if t.on.contains(w) {
                let iw = t.index[w];
                let lv = t.low.get_mut(v).unwrap();
                *lv = (*lv).min(iw);
            }
        }
        if t.low[v] == t.index[v] {
            let mut comp = Vec::new();
            loop {
                let w = t.stack.pop().unwrap();
                t.on.remove(w);
                comp.push(w.to_string());
                if w == v {
                    break;
                }
            }
            if comp.len() > 1 {
                comp.sort();
                t.out.push(comp);
            }
        }
    }
    let mut t = T {
        g: graph,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on: BTreeSet::new(),
        out: Vec::new(),
    };
    for v in graph.keys() {
        if !t.index.contains_key(v.as_str()) {
            visit(&mut t, v);
        }
    }
    t.out
}

/// The import graph of `src/`: module → modules it names (not its own ancestors).
fn import_graph(src: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let mut files = Vec::new();
    sources(src, &mut files);
    files.sort();
    let named: Vec<(String, PathBuf)> = files
        .into_iter()
        .filter_map(|f| module_of(src, &f).map(|m| (m, f)))
        .collect();
    let modules: BTreeSet<String> = named.iter().map(|(m, _)| m.clone()).collect();
    let mut graph = BTreeMap::new();
    for (m, f) in &named {
        let text = code(&std::fs::read_to_string(f).unwrap());
        let parent = m.rsplit_once("::").map_or("", |p| p.0);
        let mut refs = paths_after(&text, "crate::");
        refs.extend(paths_after(&text, "super::").into_iter().map(|p| {
            if parent.is_empty() {
                p
            } else {
                format!("{parent}::{p}")
            }
        }));
        let edges: BTreeSet<String> = refs
            .iter()
            .filter_map(|r| resolve(&modules, r))
            .filter(|t| t != m && !m.starts_with(&format!("{t}::")))
            .collect();
        graph.insert(m.clone(), edges);
    }
    graph
}

#[test]
fn modules_import_each_other_without_a_cycle() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let graph = import_graph(&src);
    // The graph is the crate's: the stages and the algorithms they call are all in it.
    for (stage, uses) in [
        ("stages::lod", "build_dir"),
        ("stages::tiles", "build_dir"),
        ("stages::mesh", "build_dir"),
        ("stages::ingest", "cloud"),
        ("build", "stages::publish"),
    ] {
        let within = |m: &str, top: &str| m == top || m.starts_with(&format!("{top}::"));
        let seen = graph
            .iter()
            .any(|(m, to)| within(m, stage) && to.iter().any(|t| within(t, uses)));
        assert!(seen, "{stage} → {uses} not seen");
    }
    let found = cycles(&graph);
    let describe: Vec<String> = found
        .iter()
        .map(|c| {
            let edges: Vec<String> = c
                .iter()
                .flat_map(|a| {
                    graph[a]
                        .iter()
                        .filter(|b| c.contains(b))
                        .map(move |b| format!("{a} → {b}"))
                })
                .collect();
            edges.join(", ")
        })
        .collect();
    assert!(found.is_empty(), "import cycles: {describe:#?}");
}

/// No stage imports another stage, and only the commands that run stages (`build`, and
/// `compare`, which meshes a region's tiles with the mesh stage's settings) import one: the
/// algorithms import none.
#[test]
fn stages_import_no_stage() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let graph = import_graph(&src);
    let stage_of = |m: &str| -> Option<String> {
        let rest = m.strip_prefix("stages::")?;
        Some(rest.split("::").next().unwrap().to_string())
    };
    let stages: BTreeSet<String> = graph.keys().filter_map(|m| stage_of(m)).collect();
    assert!(
        ["ingest", "mesh", "quality", "lod", "tiles", "publish"]
            .iter()
            .all(|s| stages.contains(*s)),
        "{stages:?}"
    );
    let mut wrong = Vec::new();
    for (m, to) in &graph {
        let top = m.split("::").next().unwrap();
        for t in to.iter().filter(|t| stage_of(t).is_some()) {
            let allowed = match stage_of(m) {
                Some(own) => stage_of(t) == Some(own),
                None => ["build", "compare"].contains(&top),
            };
            if !allowed {
                wrong.push(format!("{m} → {t}"));
            }
        }
    }
    assert!(wrong.is_empty(), "imports of a stage: {wrong:#?}");
}

/// The cycle finder finds a cycle, and the path reader expands braces.
#[test]
fn a_cycle_is_found() {
    let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let edge = |g: &mut BTreeMap<String, BTreeSet<String>>, a: &str, b: &str| {
        g.entry(a.into()).or_default().insert(b.into());
        g.entry(b.into()).or_default();
    };
    edge(&mut g, "a", "b");
    edge(&mut g, "b", "c");
    edge(&mut g, "c", "a");
    edge(&mut g, "c", "d");
    assert_eq!(cycles(&g), vec![vec!["a", "b", "c"]]);
    assert_eq!(
        paths_after(
            "use crate::{x::Y, z}; crate::w::f(); my_crate::q",
            "crate::"
        ),
        vec!["x::Y", "z", "w::f"]
    );
}

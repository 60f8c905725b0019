//! The house's shape, read from the checkout itself (no footage): every
//! crate depends only on crates of lower layers (the table in
//! docs/ARCHITECTURE.md), and no two files of the product import each
//! other, directly or round a longer circle.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `facereel-x` -> layer, from the table under "# Architecture".
fn layers() -> BTreeMap<String, usize> {
    let doc = std::fs::read_to_string(root().join("docs/ARCHITECTURE.md")).unwrap();
    let mut out = BTreeMap::new();
    for line in doc.lines() {
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        if cells.len() < 4 {
            continue;
        }
        let Ok(layer) = cells[1].parse::<usize>() else {
            continue;
        };
        // The names in backticks: `facereel-media`, `facereel-face`.
        for (i, name) in cells[2].split('`').enumerate() {
            if i % 2 == 1 && name.starts_with("facereel") {
                out.insert(name.to_string(), layer);
            }
        }
    }
    out
}

/// The `facereel-*` names under a manifest's `[dependencies]`.
fn internal_deps(manifest: &Path) -> BTreeSet<String> {
    let text = std::fs::read_to_string(manifest).unwrap();
    let mut in_deps = false;
    let mut out = BTreeSet::new();
    for line in text.lines() {
        let line = line.trim();
        if line.starts_with('[') {
            in_deps = line == "[dependencies]";
            continue;
        }
        if in_deps && line.starts_with("facereel-") {
            let name = line.split(['.', ' ', '=']).next().unwrap_or("");
            out.insert(name.to_string());
        }
    }
    out
}

fn package_name(manifest: &Path) -> String {
    let text = std::fs::read_to_string(manifest).unwrap();
    text.lines()
        .find_map(|l| l.strip_prefix("name = \""))
        .and_then(|l| l.strip_suffix('"'))
        .unwrap_or_default()
        .to_string()
}

#[test]
fn every_crate_depends_only_on_lower_layers() {
    let layers = layers();
    let mut manifests: Vec<PathBuf> = std::fs::read_dir(root().join("crates"))
        .unwrap()
        .map(|e| e.unwrap().path().join("Cargo.toml"))
        .filter(|p| p.is_file())
        .collect();
    manifests.push(root().join("Cargo.toml"));
    assert!(manifests.len() >= 10, "{manifests:?}");
    for m in &manifests {
        let name = package_name(m);
        let Some(&mine) = layers.get(&name) else {
            panic!(
                "{name} ({}) has no layer in docs/ARCHITECTURE.md",
                m.display()
            );
        };
        for dep in internal_deps(m) {
            let Some(&theirs) = layers.get(&dep) else {
                panic!("{dep} has no layer in docs/ARCHITECTURE.md");
            };
            assert!(
                theirs < mine,
                "{name} (layer {mine}) depends on {dep} (layer {theirs}): a crate uses only lower layers"
            );
        }
    }
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// A file's module path inside its crate: `src/a/b.rs` and `src/a/b/mod.rs` are `[a, b]`.
fn module_of(file: &Path, src: &Path) -> Vec<String> {
    let rel = file.strip_prefix(src).unwrap().with_extension("");
    let mut parts: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    if matches!(
        parts.last().map(String::as_str),
        Some("mod" | "lib" | "main")
    ) {
        parts.pop();
    }
    parts
}

/// The files `file` names through `crate::`, `super::` and `self::` paths
/// outside its tests and comments, leaving out its own submodules (a module
/// declares and re-exports its children).
fn imports(
    file: &Path,
    me: &[String],
    modules: &BTreeMap<Vec<String>, PathBuf>,
) -> BTreeSet<PathBuf> {
    let text = std::fs::read_to_string(file).unwrap();
    let code = text.split("#[cfg(test)]").next().unwrap_or("");
    let mut out = BTreeSet::new();
    for line in code.lines().filter(|l| !l.trim_start().starts_with("//")) {
        for (i, _) in line.match_indices("::") {
            let head = &line[..i];
            let start = head
                .rfind(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
                .map_or(0, |k| k + 1);
            let base: Vec<String> = match &head[start..] {
                "crate" => Vec::new(),
                "super" => me[..me.len().saturating_sub(1)].to_vec(),
                "self" => me.to_vec(),
                _ => continue,
            };
            let path: Vec<String> = line[i + 2..]
                .split("::")
                .map(|s| {
                    s.chars()
                        .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                        .collect::<String>()
                })
                .take_while(|s| !s.is_empty() && s.chars().all(|c| !c.is_ascii_uppercase()))
                .collect();
            let full: Vec<String> = base.into_iter().chain(path).collect();
            for k in (1..=full.len()).rev() {
                if let Some(f) = modules.get(&full[..k]) {
                    let descendant = k > me.len() && full[..me.len()] == *me;
                    if f != file && !descendant {
                        out.insert(f.clone());
                    }
                    break;
                }
            }
        }
    }
    out
}

/// Strongly connected components of more than one file (Tarjan).
fn circles(graph: &BTreeMap<PathBuf, BTreeSet<PathBuf>>) -> Vec<Vec<PathBuf>> {
    struct T<'a> {
        g: &'a BTreeMap<PathBuf, BTreeSet<PathBuf>>,
        index: BTreeMap<&'a PathBuf, usize>,
        low: BTreeMap<&'a PathBuf, usize>,
        stack: Vec<&'a PathBuf>,
        on: BTreeSet<&'a PathBuf>,
        out: Vec<Vec<PathBuf>>,
    }
    fn visit<'a>(t: &mut T<'a>, v: &'a PathBuf) {
        let n = t.index.len();
        t.index.insert(v, n);
        t.low.insert(v, n);
        t.stack.push(v);
        t.on.insert(v);
        let g = t.g;
        for w in &g[v] {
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
            while let Some(w) = t.stack.pop() {
                t.on.remove(w);
                comp.push(w.clone());
                if w == v {
                    break;
                }
            }
            if comp.len() > 1 {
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
        if !t.index.contains_key(v) {
            visit(&mut t, v);
        }
    }
    t.out
}

fn graph_of(src: &Path) -> BTreeMap<PathBuf, BTreeSet<PathBuf>> {
    let mut files = Vec::new();
    rust_files(src, &mut files);
    let modules: BTreeMap<Vec<String>, PathBuf> = files
        .iter()
        .map(|f| (module_of(f, src), f.clone()))
        .collect();
    files
        .iter()
        .map(|f| {
            let me = module_of(f, src);
            (f.clone(), imports(f, &me, &modules))
        })
        .filter(|(f, _)| f.file_name().is_some_and(|n| n != "main.rs"))
        .map(|(f, d)| {
            (
                f,
                d.into_iter().filter(|g| !g.ends_with("main.rs")).collect(),
            )
        })
        .collect()
}

#[test]
fn no_files_of_the_product_import_each_other() {
    let mut srcs: Vec<PathBuf> = std::fs::read_dir(root().join("crates"))
        .unwrap()
        .map(|e| e.unwrap().path().join("src"))
        .filter(|p| p.is_dir())
        .collect();
    srcs.push(root().join("src"));
    let mut found = Vec::new();
    for src in &srcs {
        found.extend(circles(&graph_of(src)));
    }
    assert!(found.is_empty(), "files that import each other: {found:?}");
}

/// The checker itself finds a circle: two files of a made-up crate naming
/// each other, and one round three files.
#[test]
fn the_circle_check_finds_planted_circles() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path();
    std::fs::write(src.join("lib.rs"), "mod a;\nmod b;\nmod c;\nmod d;\n").unwrap();
    std::fs::write(src.join("a.rs"), "use crate::b::X;\n").unwrap();
    std::fs::write(src.join("b.rs"), "use super::a::Y;\n").unwrap();
    std::fs::write(src.join("c.rs"), "fn f() { crate::d::g(); }\n").unwrap();
    std::fs::write(src.join("d.rs"), "// crate::c::h() in a comment\n").unwrap();
    let found = circles(&graph_of(src));
    assert_eq!(found.len(), 1, "{found:?}");
    assert_eq!(found[0].len(), 2);
    std::fs::write(src.join("d.rs"), "use crate::e::Z;\n").unwrap();
    std::fs::write(src.join("e.rs"), "use crate::c::W;\n").unwrap();
    std::fs::write(
        src.join("lib.rs"),
        "mod a;\nmod b;\nmod c;\nmod d;\nmod e;\n",
    )
    .unwrap();
    let found = circles(&graph_of(src));
    assert_eq!(found.len(), 2, "{found:?}");
    assert!(found.iter().any(|c| c.len() == 3), "{found:?}");
}

/// Every integration test sits in one of the two tiers `scripts/test.sh`
/// runs (`synthetic::` or `real::`; tests/tests.rs), so none is left out of
/// CI by a filter.
#[test]
fn every_integration_test_is_in_a_tier() {
    // `--list` names ignored tests too.
    let all = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["--list", "--format", "terse"])
        .output()
        .unwrap();
    assert!(all.status.success());
    let text = String::from_utf8_lossy(&all.stdout);
    let names: Vec<&str> = text
        .lines()
        .filter_map(|l| l.strip_suffix(": test"))
        .collect();
    assert!(names.len() > 100, "{text}");
    assert!(names.contains(&"synthetic::layering::every_integration_test_is_in_a_tier"));
    assert!(
        names
            .iter()
            .any(|n| n.ends_with("::child_load_without_runtime")),
        "ignored tests are listed too"
    );
    let outside: Vec<&&str> = names
        .iter()
        .filter(|n| !n.starts_with("synthetic::") && !n.starts_with("real::"))
        .collect();
    assert!(outside.is_empty(), "tests outside both tiers: {outside:?}");
}

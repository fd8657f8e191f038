//! No import circle in any of fidnet's crates (the library under `src/`, the binary under
//! `src/bin/fidnet/`, the Python extension under `python/src/`): the graph of `crate::…`, `super::…`
//! and `self::…` paths between each crate's files (re-exports followed to the file that defines the
//! item) has no cycle. A file naming its own parent module's items is not counted (a child may use
//! what its parent holds).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Every `.rs` file under `dir` by module path (`""` for the crate root and `mod.rs`, `gpu::conv`,
/// …), comments removed; the folders in `skip` (another crate's) are left out.
fn read_modules(dir: &Path, prefix: &[String], skip: &[&Path], out: &mut BTreeMap<String, String>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if skip.contains(&path.as_path()) {
            continue;
        }
        let stem = path.file_stem().unwrap().to_string_lossy().into_owned();
        let mut name = prefix.to_vec();
        if path.is_dir() {
            name.push(stem);
            read_modules(&path, &name, skip, out);
            continue;
        }
        if path.extension().is_none_or(|e| e != "rs") {
            continue;
        }
        let is_root = prefix.is_empty() && (stem == "lib" || stem == "main");
        if stem != "mod" && !is_root {
            name.push(stem);
        }
        let text = std::fs::read_to_string(&path).unwrap();
        let code: Vec<&str> = text
            .lines()
            .map(|l| l.split("//").next().unwrap())
            .collect();
        out.insert(name.join("::"), code.join("\n"));
    }
}

fn is_ident(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

/// Reads `ident(::ident)*` at `s`; returns the segments and the rest.
fn path_at(s: &str) -> (Vec<String>, &str) {
    let mut parts = vec![];
    let mut rest = s;
    loop {
        let n = rest.find(|c: char| !is_ident(c)).unwrap_or(rest.len());
        if n == 0 {
            break;
        }
        parts.push(rest[..n].to_string());
        rest = &rest[n..];
        match rest.strip_prefix("::") {
            Some(r) if r.starts_with(is_ident) => rest = r,
            _ => break,
        }
    }
    (parts, rest)
}

/// The paths a file names from `crate`, `super` or `self`, brace groups expanded one level.
fn referenced_paths(code: &str) -> Vec<Vec<String>> {
    let mut found = vec![];
    for (i, _) in code.match_indices(['c', 's']) {
        if code[..i].ends_with(|c: char| is_ident(c) || c == ':') {
            continue;
        }
        let (base, rest) = path_at(&code[i..]);
        if !matches!(
            base.first().map(String::as_str),
            Some("crate" | "super" | "self")
        ) {
            continue;
        }
        found.push(base.clone());
        if let Some(group) = rest.strip_prefix("::{") {
            let end = group.find('}').unwrap_or(group.len());
            for item in group[..end].split(',') {
                let (item, _) = path_at(item.trim());
                if !item.is_empty() && item[0] != "self" {
                    found.push(base.iter().chain(&item).cloned().collect());
                }
            }
        }
    }
    found
}

struct Graph {
    modules: BTreeMap<String, String>,
    /// `module → item name → the module that defines it`, from `pub use` lines.
    reexports: BTreeMap<String, BTreeMap<String, String>>,
}

impl Graph {
    /// The file a path lands in, seen from `cur` (the longest module prefix, re-exports followed).
    fn resolve(&self, cur: &str, path: &[String]) -> Option<String> {
        let mut base: Vec<&str> = cur.split("::").filter(|s| !s.is_empty()).collect();
        let mut rest = path;
        match path.first()?.as_str() {
            "crate" => {
                base.clear();
                rest = &path[1..];
            }
            "super" => {
                while rest.first().map(String::as_str) == Some("super") {
                    base.pop();
                    rest = &rest[1..];
                }
            }
            "self" => rest = &rest[1..],
            _ => return None,
        }
        let mut best = None;
        for i in 0..=rest.len() {
            let candidate: Vec<&str> = base
                .iter()
                .copied()
                .chain(rest[..i].iter().map(String::as_str))
                .collect();
            let candidate = candidate.join("::");
            if self.modules.contains_key(&candidate) {
                if let Some(target) = rest
                    .get(i)
                    .and_then(|n| self.reexports.get(&candidate)?.get(n))
                {
                    return Some(target.clone());
                }
                best = Some(candidate);
            }
        }
        best
    }
}

/// One crate of fidnet: its name and root folder (the crate root file is `lib.rs` or `main.rs` in
/// it), with the folders inside that belong to another crate.
struct Crate {
    name: &'static str,
    root: PathBuf,
    skip: Vec<PathBuf>,
}

/// fidnet's crates, or with `FIDNET_MODULE_GRAPH_DIR` the same folders of another checkout (an
/// older tree, to see the test fail on it).
fn crates() -> Vec<Crate> {
    let top = std::env::var_os("FIDNET_MODULE_GRAPH_DIR")
        .map_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")), PathBuf::from);
    vec![
        Crate {
            name: "library",
            root: top.join("src"),
            skip: vec![top.join("src/bin")],
        },
        Crate {
            name: "binary",
            root: top.join("src/bin/fidnet"),
            skip: vec![],
        },
        Crate {
            name: "python extension",
            root: top.join("python/src"),
            skip: vec![],
        },
    ]
}

fn modules_of(c: &Crate) -> BTreeMap<String, String> {
    let skip: Vec<&Path> = c.skip.iter().map(PathBuf::as_path).collect();
    let mut modules = BTreeMap::new();
    read_modules(&c.root, &[], &skip, &mut modules);
    modules
}

impl Graph {
    /// The graph of `modules` (module path → code), with their `pub use` re-exports.
    fn of(modules: BTreeMap<String, String>) -> Graph {
        let mut g = Graph {
            modules,
            reexports: BTreeMap::new(),
        };
        // Re-exports, resolved twice so that one re-exporting another lands on the defining file.
        for _ in 0..2 {
            let mut reexports = BTreeMap::new();
            for (m, code) in &g.modules {
                for line in code
                    .lines()
                    .filter_map(|l| l.trim().strip_prefix("pub use "))
                {
                    // `pub use child::Item;` is relative to this module.
                    let anchored =
                        ["crate", "super", "self"].contains(&path_at(line).0[0].as_str());
                    let line = match anchored {
                        true => format!(" {line}"),
                        false => format!(" self::{line}"),
                    };
                    for path in referenced_paths(&line) {
                        let (Some(name), Some(target)) = (path.last(), g.resolve(m, &path)) else {
                            continue;
                        };
                        if target != *m {
                            let items = reexports.entry(m.clone()).or_insert_with(BTreeMap::new);
                            items.insert(name.clone(), target);
                        }
                    }
                }
            }
            g.reexports = reexports;
        }
        g
    }

    /// File → the files it names (not itself, not its ancestors).
    fn edges(&self) -> BTreeMap<String, BTreeSet<String>> {
        let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        for (m, code) in &self.modules {
            let out = edges.entry(m.clone()).or_default();
            for path in referenced_paths(code) {
                let Some(target) = self.resolve(m, &path) else {
                    continue;
                };
                let is_ancestor = target.is_empty() || m.starts_with(&format!("{target}::"));
                if target != *m && !is_ancestor {
                    out.insert(target);
                }
            }
        }
        edges
    }
}

/// The strongly connected components with more than one file (Tarjan).
fn circles(edges: &BTreeMap<String, BTreeSet<String>>) -> Vec<Vec<String>> {
    struct State<'a> {
        edges: &'a BTreeMap<String, BTreeSet<String>>,
        index: BTreeMap<&'a str, usize>,
        low: BTreeMap<&'a str, usize>,
        stack: Vec<&'a str>,
        found: Vec<Vec<String>>,
    }
    fn visit<'a>(st: &mut State<'a>, v: &'a str) {
        let i = st.index.len();
        st.index.insert(v, i);
        st.low.insert(v, i);
        st.stack.push(v);
        let edges = st.edges;
        for w in edges.get(v).into_iter().flatten() {
            if !st.index.contains_key(w.as_str()) {
                visit(st, w);
                let lw = st.low[w.as_str()];
                st.low.insert(v, st.low[v].min(lw));
            } else if st.stack.contains(&w.as_str()) {
                let iw = st.index[w.as_str()];
                st.low.insert(v, st.low[v].min(iw));
            }
        }
        if st.low[v] == st.index[v] {
            let at = st.stack.iter().rposition(|&x| x == v).unwrap();
            let component: Vec<String> = st.stack.drain(at..).map(String::from).collect();
            if component.len() > 1 {
                st.found.push(component);
            }
        }
    }
    let mut st = State {
        edges,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: vec![],
        found: vec![],
    };
    for v in edges.keys() {
        if !st.index.contains_key(v.as_str()) {
            visit(&mut st, v);
        }
    }
    st.found
}

#[test]
fn no_import_circle_in_any_crate() {
    let mut report = vec![];
    for c in crates() {
        let g = Graph::of(modules_of(&c));
        assert!(!g.modules.is_empty(), "no files under {}", c.root.display());
        let edges = g.edges();
        let n: usize = edges.values().map(BTreeSet::len).sum();
        let found = circles(&edges);
        println!(
            "{}: {} files, {n} edges between them, {} circles",
            c.name,
            g.modules.len(),
            found.len()
        );
        for circle in found {
            report.push(format!("{}: {}", c.name, circle.join(" -> ")));
        }
    }
    assert!(report.is_empty(), "import circles:\n{}", report.join("\n"));
}

/// The checker finds a circle where there is one: `dispatch` naming the context and the context
/// naming `dispatch` (the circle this crate had until the buffer registry became a leaf), and a
/// re-export followed to its file.
#[test]
fn a_circle_is_found() {
    let mut modules = BTreeMap::new();
    modules.insert(String::new(), "pub use context::GpuContext;".to_string());
    modules.insert("context".into(), "use super::dispatch::Registry;".into());
    modules.insert("dispatch".into(), "use super::{GpuContext, Region};".into());
    let edges = Graph::of(modules).edges();
    assert_eq!(
        circles(&edges),
        vec![vec!["context".to_string(), "dispatch".to_string()]]
    );
}

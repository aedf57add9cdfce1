//! The house rule of the workspace: no circle of module imports in any crate. Each crate's
//! modules are read from its `src/`, an edge drawn for every path into a sibling, a child
//! (`child::…` under its `mod child;`) or a parent (`super::…`), `crate::…` paths resolved
//! through the crate root's re-exports; test modules are left out. `POISE_LAYOUT=1` prints
//! every crate's modules and what each imports.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Module path (`""` for the root, `"commands::bench"`) → its source, test module cut off.
fn modules(src: &Path) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    let mut stack = vec![src.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            if p.extension().is_none_or(|x| x != "rs") {
                continue;
            }
            let rel = p.strip_prefix(src).unwrap().with_extension("");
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
            // A binary's main is its own crate root: not a module of the library.
            if rel == Path::new("main") {
                continue;
            }
            let text = std::fs::read_to_string(&p).unwrap();
            let code = match text.find("#[cfg(test)]\nmod tests") {
                Some(i) => text[..i].to_string(),
                None => text,
            };
            out.insert(parts.join("::"), without_comments(&code));
        }
    }
    out
}

fn without_comments(code: &str) -> String {
    code.lines()
        .map(|l| match l.find("//") {
            Some(i) => &l[..i],
            None => l,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// Identifier paths after `prefix` in `code` (`crate::a::b::C` → `a::b::C`), with
/// `use prefix{a, b::{c, d}}` groups expanded.
fn paths_after(code: &str, prefix: &str) -> Vec<String> {
    let mut out = Vec::new();
    let bytes = code.as_bytes();
    let mut at = 0;
    while let Some(i) = code[at..].find(prefix) {
        let start = at + i;
        at = start + prefix.len();
        // Only at a word boundary: `poise_crate::` is not `crate::`.
        if start > 0 && (bytes[start - 1].is_ascii_alphanumeric() || bytes[start - 1] == b'_') {
            continue;
        }
        expand(&code[at..], String::new(), &mut out);
    }
    out
}

/// Expand the path (or brace group) at the start of `rest`, under `base`.
fn expand(rest: &str, base: String, out: &mut Vec<String>) {
    if let Some(inner) = rest.strip_prefix('{') {
        let mut depth = 0;
        let mut item = String::new();
        for c in inner.chars() {
            match c {
                '{' => depth += 1,
                '}' if depth == 0 => break,
                '}' => depth -= 1,
                ',' if depth == 0 => {
                    expand(item.trim(), base.clone(), out);
                    item.clear();
                    continue;
                }
                _ => {}
            }
            item.push(c);
        }
        expand(item.trim(), base, out);
        return;
    }
    let word: String = rest
        .chars()
        .take_while(|c| c.is_ascii_alphanumeric() || *c == '_' || *c == ':')
        .collect();
    let word = word.trim_end_matches(':');
    if word.is_empty() {
        return;
    }
    let full = if base.is_empty() {
        word.to_string()
    } else {
        format!("{base}::{word}")
    };
    let after = &rest[word.len()..];
    if let Some(group) = after.strip_prefix("::{") {
        expand(&format!("{{{group}"), full, out);
    } else {
        out.push(full);
    }
}

/// The longest module that `path` (relative to the root) names.
fn module_of(path: &str, mods: &BTreeMap<String, String>) -> Option<String> {
    let parts: Vec<&str> = path.split("::").collect();
    (1..=parts.len())
        .rev()
        .map(|n| parts[..n].join("::"))
        .find(|m| mods.contains_key(m))
}

fn parent(m: &str) -> String {
    m.rsplit_once("::")
        .map_or(String::new(), |(p, _)| p.to_string())
}

/// Each module's imports: the modules of its crate it names.
fn graph(src: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let mods = modules(src);
    // `pub use a::b::C;` at the root: `crate::C` means module `a::b`.
    let root = mods.get("").cloned().unwrap_or_default();
    let mut reexports: BTreeMap<String, String> = BTreeMap::new();
    for line in root.lines() {
        if let Some(rest) = line.trim().strip_prefix("pub use ") {
            let mut items = Vec::new();
            expand(rest.trim_end_matches(';'), String::new(), &mut items);
            for item in items {
                if let (Some((_, name)), Some(m)) =
                    (item.rsplit_once("::"), module_of(&item, &mods))
                {
                    reexports.insert(name.to_string(), m);
                }
            }
        }
    }
    let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (m, code) in &mods {
        let edges = g.entry(m.clone()).or_default();
        if m.is_empty() {
            // The root only declares and re-exports.
            continue;
        }
        for p in paths_after(code, "crate::") {
            let target = module_of(&p, &mods).or_else(|| reexports.get(&p).cloned());
            if let Some(t) = target.filter(|t| t != m && !t.is_empty()) {
                edges.insert(t);
            }
        }
        let up = parent(m);
        for p in paths_after(code, "super::") {
            let full = if up.is_empty() {
                p.clone()
            } else {
                format!("{up}::{p}")
            };
            if let Some(t) = module_of(&full, &mods).filter(|t| t != m) {
                edges.insert(t);
            }
        }
        // Children it names by their own name.
        for child in mods.keys().filter(|c| parent(c) == *m && !c.is_empty()) {
            let name = child.rsplit("::").next().unwrap();
            if !paths_after(code, &format!("{name}::")).is_empty() {
                edges.insert(child.clone());
            }
        }
    }
    g
}

/// A circle in `g`, if there is one.
fn circle(g: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        n: &str,
        g: &BTreeMap<String, BTreeSet<String>>,
        state: &mut BTreeMap<String, u8>,
        path: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        state.insert(n.to_string(), 1);
        path.push(n.to_string());
        for m in g.get(n).into_iter().flatten() {
            match state.get(m).copied().unwrap_or(0) {
                1 => {
                    let i = path.iter().position(|p| p == m).unwrap();
                    let mut c = path[i..].to_vec();
                    c.push(m.clone());
                    return Some(c);
                }
                0 => {
                    if let Some(c) = visit(m, g, state, path) {
                        return Some(c);
                    }
                }
                _ => {}
            }
        }
        path.pop();
        state.insert(n.to_string(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for n in g.keys() {
        if state.get(n).copied().unwrap_or(0) == 0
            && let Some(c) = visit(n, g, &mut state, &mut Vec::new())
        {
            return Some(c);
        }
    }
    None
}

/// Every workspace member's `src/` with a library or binary in it.
fn crate_dirs() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let manifest = std::fs::read_to_string(root.join("Cargo.toml")).unwrap();
    let members = manifest
        .split("members = [")
        .nth(1)
        .and_then(|r| r.split(']').next())
        .unwrap();
    members
        .split(',')
        .map(|m| m.trim().trim_matches('"'))
        .filter(|m| !m.is_empty())
        .map(|m| root.join(m).join("src"))
        .filter(|d| d.is_dir())
        .collect()
}

#[test]
fn no_crate_has_a_circle_of_module_imports() {
    let print = std::env::var_os("POISE_LAYOUT").is_some();
    let dirs = crate_dirs();
    assert!(dirs.len() >= 15, "{dirs:?}");
    let mut circles = Vec::new();
    for dir in dirs {
        let g = graph(&dir);
        if print {
            println!("{}", dir.parent().unwrap().display());
            for (m, edges) in &g {
                let name = if m.is_empty() { "(root)" } else { m };
                let e: Vec<&str> = edges.iter().map(String::as_str).collect();
                println!("  {name} -> {}", e.join(", "));
            }
        }
        if let Some(c) = circle(&g) {
            circles.push(format!("{}: {}", dir.display(), c.join(" -> ")));
        }
    }
    assert!(
        circles.is_empty(),
        "circles of module imports:\n{}",
        circles.join("\n")
    );
}

#[test]
fn a_circle_is_found_where_there_is_one() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path();
    std::fs::write(
        src.join("lib.rs"),
        "pub mod a;\npub mod b;\npub use a::A;\n",
    )
    .unwrap();
    std::fs::write(src.join("a.rs"), "use crate::b::B;\npub struct A;\n").unwrap();
    std::fs::write(src.join("b.rs"), "pub struct B(crate::A);\n").unwrap();
    let g = graph(src);
    assert_eq!(g["a"], BTreeSet::from(["b".to_string()]));
    assert_eq!(g["b"], BTreeSet::from(["a".to_string()]));
    assert!(circle(&g).is_some());
    // A parent that names its child and a child that names its parent's item: a circle.
    std::fs::create_dir(src.join("c")).unwrap();
    std::fs::write(src.join("b.rs"), "pub struct B;\n").unwrap();
    std::fs::write(
        src.join("c/mod.rs"),
        "mod d;\npub fn f() { d::g() }\npub struct S;\n",
    )
    .unwrap();
    std::fs::write(src.join("c/d.rs"), "pub fn g() { let _ = super::S; }\n").unwrap();
    std::fs::write(src.join("lib.rs"), "pub mod a;\npub mod b;\npub mod c;\n").unwrap();
    let g = graph(src);
    assert!(g["c"].contains("c::d") && g["c::d"].contains("c"), "{g:?}");
    assert!(circle(&g).is_some());
    // Comments and test modules do not count.
    std::fs::write(
        src.join("c/d.rs"),
        "// super::S\npub fn g() {}\n#[cfg(test)]\nmod tests {\n    use super::*;\n}\n",
    )
    .unwrap();
    assert!(circle(&graph(src)).is_none());
}

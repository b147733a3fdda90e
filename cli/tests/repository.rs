//! Checks over the repository itself: every relative link in its Markdown resolves, and no
//! source files of a crate import each other in a circle.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fs;
use std::path::{Component, Path, PathBuf};

fn repository() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("cli/ sits in the workspace")
        .to_path_buf()
}

/// Folders no check reads: build output, evaluation runs, git, fuzz corpora.
const SKIPPED: [&str; 6] = [
    "target",
    "runs",
    ".git",
    "corpus",
    "crashes",
    "node_modules",
];

fn files_under(dir: &Path, ext: &str, out: &mut Vec<PathBuf>) {
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        let name = e.file_name().to_string_lossy().to_string();
        if p.is_dir() {
            if !SKIPPED.contains(&name.as_str()) && !name.starts_with('.') {
                files_under(&p, ext, out);
            }
        } else if name.ends_with(ext) {
            out.push(p);
        }
    }
}

// ---- links ----

/// GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens.
fn anchor_of(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
            _ => None,
        })
        .collect()
}

/// The anchors of a Markdown file's headings (outside code blocks).
fn anchors(text: &str) -> BTreeSet<String> {
    let mut code = false;
    let mut out = BTreeSet::new();
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            code = !code;
        } else if !code && line.starts_with('#') {
            out.insert(anchor_of(line.trim_start_matches('#')));
        }
    }
    out
}

/// Every `](target)` of a Markdown file outside code blocks and inline code.
fn link_targets(text: &str) -> Vec<String> {
    let mut code = false;
    let mut out = Vec::new();
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            code = !code;
            continue;
        }
        if code {
            continue;
        }
        // Inline code spans hold no links.
        let plain: String = line
            .split('`')
            .enumerate()
            .filter(|(i, _)| i % 2 == 0)
            .map(|(_, s)| s)
            .collect::<Vec<_>>()
            .join(" ");
        let mut rest = plain.as_str();
        while let Some(i) = rest.find("](") {
            let after = &rest[i + 2..];
            let Some(end) = after.find(')') else { break };
            out.push(after[..end].trim().to_string());
            rest = &after[end..];
        }
    }
    out
}

fn normalise(p: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            Component::ParentDir => {
                out.pop();
            }
            Component::CurDir => {}
            c => out.push(c),
        }
    }
    out
}

/// Broken relative links of every Markdown file under `root`, as "file: target (why)".
fn broken_links(root: &Path) -> Vec<String> {
    let mut docs = Vec::new();
    files_under(root, ".md", &mut docs);
    let mut broken = Vec::new();
    for doc in &docs {
        let text = fs::read_to_string(doc).unwrap();
        let shown = doc.strip_prefix(root).unwrap_or(doc).display().to_string();
        for target in link_targets(&text) {
            if target.contains("://") || target.starts_with("mailto:") || target.is_empty() {
                continue;
            }
            let (path, anchor) = match target.split_once('#') {
                Some((p, a)) => (p, Some(a)),
                None => (target.as_str(), None),
            };
            let resolved = if path.is_empty() {
                doc.clone()
            } else {
                normalise(&doc.parent().unwrap().join(path))
            };
            if !resolved.starts_with(root) {
                broken.push(format!("{shown}: {target} (outside the repository)"));
            } else if !resolved.exists() {
                broken.push(format!("{shown}: {target} (no such file)"));
            } else if let Some(a) =
                anchor.filter(|_| resolved.extension().is_some_and(|e| e == "md"))
            {
                let text = fs::read_to_string(&resolved).unwrap();
                if !anchors(&text).contains(a) {
                    broken.push(format!("{shown}: {target} (no heading with that anchor)"));
                }
            }
        }
    }
    broken
}

#[test]
fn every_relative_link_in_the_docs_resolves() {
    let root = repository();
    let broken = broken_links(&root);
    assert!(
        broken.is_empty(),
        "broken links (fix the path, or the heading the anchor names):\n{}",
        broken.join("\n")
    );
    // The check itself: a made-up tree with one good and two broken links.
    let dir = std::env::temp_dir().join(format!("ed-links-{}", std::process::id()));
    fs::create_dir_all(dir.join("docs")).unwrap();
    fs::write(
        dir.join("README.md"),
        "# Top\n[ok](docs/a.md#part-one) [gone](docs/b.md) `[code](x.md)`\n",
    )
    .unwrap();
    fs::write(
        dir.join("docs/a.md"),
        "## Part one\n[bad anchor](../README.md#nowhere)\n",
    )
    .unwrap();
    let found = broken_links(&dir);
    fs::remove_dir_all(&dir).unwrap();
    assert_eq!(found.len(), 2, "{found:?}");
}

// ---- import circles ----

/// Source without comments, string and char literals and the `#[cfg(test)]` module at the
/// end (tests import whatever they test).
fn code_of(src: &str) -> String {
    let src = src.find("#[cfg(test)]").map_or(src, |i| &src[..i]);
    let b = src.as_bytes();
    let mut out = String::with_capacity(src.len());
    let mut i = 0;
    while i < b.len() {
        if b[i..].starts_with(b"//") {
            i = src[i..].find('\n').map_or(b.len(), |j| i + j);
        } else if b[i..].starts_with(b"/*") {
            i = src[i + 2..].find("*/").map_or(b.len(), |j| i + 2 + j + 2);
        } else if b[i] == b'"' {
            i += 1;
            while i < b.len() && b[i] != b'"' {
                i += if b[i] == b'\\' { 2 } else { 1 };
            }
            i += 1;
            out.push_str("\"\"");
        } else if b[i] == b'\'' && i + 2 < b.len() && (b[i + 2] == b'\'' || b[i + 1] == b'\\') {
            // A char literal ('a', '\n', '\u{..}'); lifetimes ('a) pass through.
            let end = src[i + 1..].find('\'').map_or(b.len(), |j| i + 1 + j + 1);
            i = end;
        } else {
            let c = src[i..].chars().next().unwrap();
            out.push(c);
            i += c.len_utf8();
        }
    }
    out
}

fn is_ident(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

/// The paths of a `use` tree: `a::{b, c::{d as e}}` -> `a::b`, `a::c::d`.
fn expand_use(tree: &str) -> Vec<Vec<String>> {
    let tree = tree.trim();
    let Some(open) = tree.find('{') else {
        let path = tree.split(" as ").next().unwrap_or("").trim();
        return if path.is_empty() {
            Vec::new()
        } else {
            vec![path.split("::").map(|s| s.trim().to_string()).collect()]
        };
    };
    let prefix: Vec<String> = tree[..open]
        .trim_end_matches(':')
        .split("::")
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .collect();
    let inner = &tree[open + 1..tree.rfind('}').unwrap_or(tree.len())];
    let (mut items, mut depth, mut cur) = (Vec::new(), 0, String::new());
    for c in inner.chars() {
        match c {
            '{' => depth += 1,
            '}' => depth -= 1,
            ',' if depth == 0 => {
                items.push(std::mem::take(&mut cur));
                continue;
            }
            _ => {}
        }
        cur.push(c);
    }
    items.push(cur);
    let mut out = Vec::new();
    for item in items {
        for tail in expand_use(&item) {
            let mut p = prefix.clone();
            if tail != ["self"] {
                p.extend(tail);
            }
            out.push(p);
        }
    }
    out
}

/// `use` statements of some code: (public, path) each.
fn uses(code: &str) -> Vec<(bool, Vec<String>)> {
    let mut out = Vec::new();
    for stmt in code.split(';') {
        let s = stmt.trim_start();
        let (public, rest) = if let Some(r) = s.strip_prefix("pub") {
            let r = r.trim_start();
            let r = if r.starts_with('(') {
                &r[r.find(')').map_or(0, |i| i + 1)..]
            } else {
                r
            };
            (true, r.trim_start())
        } else {
            (false, s)
        };
        if let Some(tree) = rest.strip_prefix("use ") {
            out.extend(expand_use(tree).into_iter().map(|p| (public, p)));
        }
    }
    out
}

/// Paths written in code outside `use` statements: `a::b::c` sequences.
fn inline_paths(code: &str) -> Vec<Vec<String>> {
    let body: String = code
        .split(';')
        .filter(|s| {
            let s = s.trim_start();
            !(s.starts_with("use ")
                || s.starts_with("pub use ")
                || s.starts_with("pub(crate) use "))
        })
        .collect::<Vec<_>>()
        .join(";");
    let chars: Vec<char> = body.chars().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < chars.len() {
        if is_ident(chars[i]) && (i == 0 || !is_ident(chars[i - 1])) {
            let mut segs = Vec::new();
            let mut j = i;
            loop {
                let start = j;
                while j < chars.len() && is_ident(chars[j]) {
                    j += 1;
                }
                segs.push(chars[start..j].iter().collect::<String>());
                let mut k = j;
                while k < chars.len() && chars[k] == ' ' {
                    k += 1;
                }
                if chars.get(k) == Some(&':') && chars.get(k + 1) == Some(&':') {
                    k += 2;
                    while k < chars.len() && chars[k] == ' ' {
                        k += 1;
                    }
                    if k < chars.len() && is_ident(chars[k]) {
                        j = k;
                        continue;
                    }
                }
                break;
            }
            if segs.len() > 1 {
                out.push(segs);
            }
            i = j.max(i + 1);
        } else {
            i += 1;
        }
    }
    out
}

/// One crate's files by module path, and what each references.
struct Crate {
    files: BTreeMap<Vec<String>, PathBuf>,
    children: HashMap<Vec<String>, BTreeSet<String>>,
    reexports: HashMap<Vec<String>, HashMap<String, Vec<String>>>,
    references: HashMap<Vec<String>, Vec<Vec<String>>>,
}

impl Crate {
    fn read(src: &Path) -> Crate {
        let mut paths = Vec::new();
        files_under(src, ".rs", &mut paths);
        let has_lib = src.join("lib.rs").exists();
        let mut c = Crate {
            files: BTreeMap::new(),
            children: HashMap::new(),
            reexports: HashMap::new(),
            references: HashMap::new(),
        };
        for p in paths {
            let rel = p.strip_prefix(src).unwrap().with_extension("");
            let mut m: Vec<String> = rel
                .iter()
                .map(|s| s.to_string_lossy().to_string())
                .collect();
            if m[0] == "bin" || (m == ["main"] && has_lib) {
                continue; // binaries are crates of their own
            }
            if matches!(m.last().map(String::as_str), Some("mod" | "lib" | "main")) {
                m.pop();
            }
            let code = code_of(&fs::read_to_string(&p).unwrap());
            let mut kids = BTreeSet::new();
            for stmt in code.split(';') {
                let words: Vec<&str> = stmt.split_whitespace().collect();
                if let Some(i) = words.iter().position(|w| *w == "mod") {
                    if i + 1 == words.len() - 1 || words.len() == i + 2 {
                        kids.insert(words[i + 1].to_string());
                    }
                }
            }
            let used = uses(&code);
            let mut re = HashMap::new();
            let mut refs = Vec::new();
            for (public, path) in used {
                match (public, path.last()) {
                    (true, Some(last)) if last != "*" => {
                        re.insert(last.clone(), path);
                    }
                    (true, _) => {}
                    (false, _) => refs.push(path),
                }
            }
            refs.extend(inline_paths(&code));
            c.children.insert(m.clone(), kids);
            c.reexports.insert(m.clone(), re);
            c.references.insert(m.clone(), refs);
            c.files.insert(m, p);
        }
        c
    }

    /// The file a path written in module `at` names (its defining file through re-exports);
    /// `None` for other crates, std and local names.
    fn resolve(&self, at: &[String], path: &[String], depth: usize) -> Option<Vec<String>> {
        let first = path.first()?;
        let (mut base, rest): (Vec<String>, &[String]) = match first.as_str() {
            "crate" => (Vec::new(), &path[1..]),
            "super" | "self" => {
                let mut base = at.to_vec();
                let mut rest = path;
                while let Some(s) = rest.first().filter(|s| *s == "super" || *s == "self") {
                    if s == "super" {
                        base.pop();
                    }
                    rest = &rest[1..];
                }
                (base, rest)
            }
            name if self.children.get(at).is_some_and(|k| k.contains(name)) => (at.to_vec(), path),
            _ => return None,
        };
        base.extend(rest.iter().cloned());
        for k in (0..=base.len()).rev() {
            let module = &base[..k];
            if !self.files.contains_key(module) {
                continue;
            }
            if let (Some(item), true) = (base.get(k), depth < 8) {
                if let Some(target) = self.reexports.get(module).and_then(|r| r.get(item)) {
                    let mut via = target.clone();
                    via.extend(base[k + 1..].iter().cloned());
                    if let Some(f) = self.resolve(module, &via, depth + 1) {
                        return Some(f);
                    }
                }
            }
            return Some(module.to_vec());
        }
        None
    }

    /// File -> the files it takes names from.
    fn edges(&self) -> BTreeMap<Vec<String>, BTreeSet<Vec<String>>> {
        let mut edges = BTreeMap::new();
        for (m, refs) in &self.references {
            let to: BTreeSet<Vec<String>> = refs
                .iter()
                .filter_map(|p| self.resolve(m, p, 0))
                .filter(|f| f != m)
                .collect();
            edges.insert(m.clone(), to);
        }
        edges
    }
}

/// Groups of two or more files that reach each other (Tarjan's strongly connected
/// components).
fn circles<T: Ord + Clone>(edges: &BTreeMap<T, BTreeSet<T>>) -> Vec<Vec<T>> {
    struct State<T> {
        index: BTreeMap<T, usize>,
        low: BTreeMap<T, usize>,
        stack: Vec<T>,
        on: BTreeSet<T>,
        next: usize,
        found: Vec<Vec<T>>,
    }
    fn visit<T: Ord + Clone>(v: &T, e: &BTreeMap<T, BTreeSet<T>>, s: &mut State<T>) {
        s.index.insert(v.clone(), s.next);
        s.low.insert(v.clone(), s.next);
        s.next += 1;
        s.stack.push(v.clone());
        s.on.insert(v.clone());
        for w in e.get(v).into_iter().flatten() {
            if !s.index.contains_key(w) {
                visit(w, e, s);
                let lw = s.low[w];
                let lv = s.low.get_mut(v).unwrap();
                *lv = (*lv).min(lw);
            } else if s.on.contains(w) {
                let iw = s.index[w];
                let lv = s.low.get_mut(v).unwrap();
                *lv = (*lv).min(iw);
            }
        }
        if s.low[v] == s.index[v] {
            let mut group = Vec::new();
            while let Some(w) = s.stack.pop() {
                s.on.remove(&w);
                let done = &w == v;
                group.push(w);
                if done {
                    break;
                }
            }
            if group.len() > 1 {
                s.found.push(group);
            }
        }
    }
    let mut s = State {
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on: BTreeSet::new(),
        next: 0,
        found: Vec::new(),
    };
    for v in edges.keys() {
        if !s.index.contains_key(v) {
            visit(v, edges, &mut s);
        }
    }
    s.found
}

#[test]
fn no_source_files_import_each_other_in_a_circle() {
    let root = repository();
    let mut found = Vec::new();
    let mut crates = 0;
    for entry in fs::read_dir(&root).unwrap().flatten() {
        let src = entry.path().join("src");
        if !entry.path().join("Cargo.toml").exists() || !src.is_dir() {
            continue;
        }
        crates += 1;
        let c = Crate::read(&src);
        for group in circles(&c.edges()) {
            let names: Vec<String> = group
                .iter()
                .map(|m| {
                    c.files[m]
                        .strip_prefix(&root)
                        .unwrap()
                        .display()
                        .to_string()
                })
                .collect();
            found.push(names.join(" <-> "));
        }
    }
    assert!(
        crates >= 10,
        "found only {crates} crates under {}",
        root.display()
    );
    assert!(
        found.is_empty(),
        "files that import each other (move what both need into a module of its own):\n{}",
        found.join("\n")
    );
    // The check itself: a made-up crate with a circle and a clean pair.
    let dir = std::env::temp_dir().join(format!("ed-circles-{}", std::process::id()));
    fs::create_dir_all(dir.join("src/net")).unwrap();
    fs::write(
        dir.join("src/lib.rs"),
        "mod a;\nmod b;\nmod net;\npub use a::A;\n",
    )
    .unwrap();
    fs::write(dir.join("src/a.rs"), "use crate::b::B;\npub struct A(B);\n").unwrap();
    fs::write(
        dir.join("src/b.rs"),
        "pub struct B;\nfn f() -> crate::A { todo!() } // crate::net\n",
    )
    .unwrap();
    fs::write(
        dir.join("src/net/mod.rs"),
        "mod wire;\npub use wire::W;\nfn g(_: wire::W) {}\n",
    )
    .unwrap();
    fs::write(
        dir.join("src/net/wire.rs"),
        "pub struct W; const S: &str = \"super::x\";\n",
    )
    .unwrap();
    let c = Crate::read(&dir.join("src"));
    let groups = circles(&c.edges());
    fs::remove_dir_all(&dir).unwrap();
    assert_eq!(groups.len(), 1, "{groups:?}");
    assert_eq!(groups[0].len(), 2, "{groups:?}");
}

//! The shape of `app/src`, checked: who may import whom.
//!
//! Every `crate::…` path in every file of `app/src` (in `use` lines and in
//! code alike; comments and strings skipped) is an edge from that file's
//! module to the module the path names. The test fails on
//! - a circle between files,
//! - an edge against the layers (a folder importing one at its own layer or
//!   above it),
//! - an edge into `control` other than through its contract, from the
//!   folders that see the loop only through it,
//! - a `super::` path outside an inline module (name the module from
//!   `crate::`, so the edge is visible here),
//! - a file over 700 lines without a comment saying why.
//!
//! `make imports` (`cargo test -p dissector-console --test it -- --nocapture architecture::`)
//! prints the folder graph. ARCHITECTURE.md states the same rules.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The layers, bottom first: a folder may import only folders of a lower
/// layer (and its own files, without a circle).
const LAYERS: &[&[&str]] = &[
    &["limits"],
    &["platform", "signals", "video"],
    &["config"],
    &["unit"],
    &["control"],
    &["input", "session"],
    &["ui"],
    &["launch"],
    &["cli"],
];

/// Folders that see the control loop only through these of its files.
const NARROW: &[(&str, &[&str])] = &[
    ("input", &["control::contract"]),
    ("session", &["control::contract", "control::records"]),
    ("ui", &["control::contract"]),
];

/// A file longer than this needs a comment saying why (`longer than 700 lines because`).
const MAX_LINES: usize = 700;

fn layer_of(top: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&top))
}

/// Source text with comments, strings and character literals blanked
/// (newlines kept, so that what remains can be scanned for paths).
fn code_only(src: &str) -> String {
    let b = src.as_bytes();
    let mut out = String::with_capacity(src.len());
    let mut i = 0;
    let keep_newlines = |s: &[u8]| s.iter().filter(|&&c| c == b'\n').map(|_| '\n').collect::<String>();
    while i < b.len() {
        let c = b[i];
        if c == b'/' && b.get(i + 1) == Some(&b'/') {
            while i < b.len() && b[i] != b'\n' {
                i += 1;
            }
        } else if c == b'/' && b.get(i + 1) == Some(&b'*') {
            let start = i;
            let mut depth = 0;
            while i < b.len() {
                if b[i] == b'/' && b.get(i + 1) == Some(&b'*') {
                    depth += 1;
                    i += 2;
                } else if b[i] == b'*' && b.get(i + 1) == Some(&b'/') {
                    depth -= 1;
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    i += 1;
                }
            }
            out.push_str(&keep_newlines(&b[start..i.min(b.len())]));
        } else if c == b'r' && (b.get(i + 1) == Some(&b'"') || b.get(i + 1) == Some(&b'#')) && !prev_is_ident(b, i) {
            // raw string r"…" or r#"…"#
            let start = i;
            let mut j = i + 1;
            let mut hashes = 0;
            while b.get(j) == Some(&b'#') {
                hashes += 1;
                j += 1;
            }
            if b.get(j) != Some(&b'"') {
                out.push(c as char);
                i += 1;
                continue;
            }
            j += 1;
            let close: Vec<u8> = std::iter::once(b'"').chain(std::iter::repeat_n(b'#', hashes)).collect();
            while j < b.len() && !b[j..].starts_with(&close) {
                j += 1;
            }
            i = (j + close.len()).min(b.len());
            out.push_str(&keep_newlines(&b[start..i]));
        } else if c == b'"' {
            let start = i;
            i += 1;
            while i < b.len() && b[i] != b'"' {
                i += if b[i] == b'\\' { 2 } else { 1 };
            }
            i = (i + 1).min(b.len());
            out.push_str(&keep_newlines(&b[start..i]));
        } else if c == b'\'' {
            // a character literal ('x', '\n', '\u{..}'), not a lifetime
            let lit = if b.get(i + 1) == Some(&b'\\') {
                b[i + 2..].iter().position(|&x| x == b'\'').map(|k| i + 2 + k + 1)
            } else if b.get(i + 2) == Some(&b'\'') {
                Some(i + 3)
            } else {
                // a multi-byte character: up to 4 bytes, then the quote
                (2..=5)
                    .find(|&k| b.get(i + k) == Some(&b'\'') && std::str::from_utf8(&b[i + 1..i + k]).is_ok_and(|s| s.chars().count() == 1))
                    .map(|k| i + k + 1)
            };
            match lit {
                Some(end) => i = end,
                None => {
                    out.push('\'');
                    i += 1;
                }
            }
        } else {
            // copy one whole UTF-8 character
            let ch = src[i..].chars().next().unwrap_or(' ');
            out.push(ch);
            i += ch.len_utf8();
        }
    }
    out
}

fn prev_is_ident(b: &[u8], i: usize) -> bool {
    i > 0 && (b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_')
}

fn is_ident(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

/// The paths after `crate::` in `code`, `use` groups expanded
/// (`crate::a::{b, c::{d}}` gives `a::b`, `a::c::d`).
fn crate_paths(code: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut at = 0;
    while let Some(k) = code[at..].find("crate::") {
        let i = at + k;
        at = i + 7;
        if code[..i].chars().next_back().is_some_and(is_ident) {
            continue; // `dissector_crate::` or similar
        }
        let (paths, _) = parse_tree(&code[at..], "");
        out.extend(paths);
    }
    out
}

/// Parses a path tree (`a::b`, `a::{b, c::d}`, `a::*`) at the start of
/// `s`; returns the leaf paths (prefixed) and how much was read.
fn parse_tree(s: &str, prefix: &str) -> (Vec<String>, usize) {
    let mut i = 0;
    let bytes: Vec<char> = s.chars().collect();
    let skip_ws = |i: &mut usize| {
        while *i < bytes.len() && bytes[*i].is_whitespace() {
            *i += 1;
        }
    };
    let mut path = prefix.to_owned();
    loop {
        skip_ws(&mut i);
        if i < bytes.len() && bytes[i] == '{' {
            i += 1;
            let mut leaves = Vec::new();
            loop {
                skip_ws(&mut i);
                if i >= bytes.len() {
                    break;
                }
                if bytes[i] == '}' {
                    i += 1;
                    break;
                }
                if bytes[i] == ',' {
                    i += 1;
                    continue;
                }
                let rest: String = bytes[i..].iter().collect();
                let (sub, used) = parse_tree(&rest, &path);
                leaves.extend(sub);
                i += used.max(1);
            }
            return (leaves, i);
        }
        let start = i;
        while i < bytes.len() && (is_ident(bytes[i]) || bytes[i] == '*') {
            i += 1;
        }
        let seg: String = bytes[start..i].iter().collect();
        if seg.is_empty() {
            return (if path.is_empty() { vec![] } else { vec![path] }, i);
        }
        if seg == "self" {
            return (vec![path], i);
        }
        if seg != "*" {
            if !path.is_empty() {
                path.push_str("::");
            }
            path.push_str(&seg);
        }
        // `as name` ends it
        let rest: String = bytes[i..].iter().collect();
        if rest.starts_with("::") {
            i += 2;
            continue;
        }
        return (vec![path], i);
    }
}

/// `super::` outside an inline module, by line number.
fn super_outside_inline_modules(code: &str) -> Vec<usize> {
    let mut found = Vec::new();
    // depth of braces, and the depths at which inline modules opened
    let mut depth = 0usize;
    let mut inline: Vec<usize> = Vec::new();
    for (n, line) in code.lines().enumerate() {
        let t = line.trim_start();
        let opens_mod =
            (t.starts_with("mod ") || t.starts_with("pub mod ") || t.starts_with("pub(crate) mod ")) && t.trim_end().ends_with('{');
        if line.contains("super::") && inline.is_empty() {
            found.push(n + 1);
        }
        for ch in line.chars() {
            match ch {
                '{' => depth += 1,
                '}' => {
                    depth = depth.saturating_sub(1);
                    if inline.last() == Some(&depth) {
                        inline.pop();
                    }
                }
                _ => {}
            }
        }
        if opens_mod {
            inline.push(depth - 1);
        }
    }
    found
}

/// The module of each file: `lib.rs` is the root (""), `a/mod.rs` is `a`,
/// `a/b.rs` is `a::b`. `main.rs` (the binary) is not a module of the library.
fn modules(src: &Path) -> BTreeMap<String, PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        let mut entries: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
        entries.sort();
        for p in entries {
            if p.is_dir() {
                walk(&p, out);
            } else if p.extension().is_some_and(|e| e == "rs") {
                out.push(p);
            }
        }
    }
    let mut files = Vec::new();
    walk(src, &mut files);
    files
        .into_iter()
        .filter(|p| p != &src.join("main.rs"))
        .map(|p| {
            let rel = p.strip_prefix(src).unwrap().with_extension("");
            let mut parts: Vec<String> = rel.components().map(|c| c.as_os_str().to_string_lossy().into_owned()).collect();
            if parts.last().is_some_and(|l| l == "mod" || l == "lib") {
                parts.pop();
            }
            (parts.join("::"), p)
        })
        .collect()
}

/// The module a path names: its longest prefix that is a module.
fn resolve<'a>(path: &str, modules: &'a BTreeMap<String, PathBuf>) -> Option<&'a str> {
    let segs: Vec<&str> = path.split("::").collect();
    (1..=segs.len())
        .rev()
        .map(|n| segs[..n].join("::"))
        .find_map(|p| modules.get_key_value(&p).map(|(k, _)| k.as_str()))
}

fn top(module: &str) -> &str {
    module.split("::").next().unwrap_or("")
}

/// A circle in `edges`, if any, as the modules along it.
fn find_cycle(edges: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    #[derive(Clone, Copy, PartialEq)]
    enum Mark {
        New,
        Open,
        Done,
    }
    fn visit(
        n: &str,
        edges: &BTreeMap<String, BTreeSet<String>>,
        mark: &mut BTreeMap<String, Mark>,
        stack: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        mark.insert(n.to_owned(), Mark::Open);
        stack.push(n.to_owned());
        for m in edges.get(n).into_iter().flatten() {
            match mark.get(m.as_str()).copied().unwrap_or(Mark::New) {
                Mark::Open => {
                    let k = stack.iter().position(|s| s == m).unwrap_or(0);
                    let mut c = stack[k..].to_vec();
                    c.push(m.clone());
                    return Some(c);
                }
                Mark::New => {
                    if let Some(c) = visit(m, edges, mark, stack) {
                        return Some(c);
                    }
                }
                Mark::Done => {}
            }
        }
        stack.pop();
        mark.insert(n.to_owned(), Mark::Done);
        None
    }
    let mut mark = BTreeMap::new();
    for n in edges.keys() {
        if mark.get(n.as_str()).copied().unwrap_or(Mark::New) == Mark::New
            && let Some(c) = visit(n, edges, &mut mark, &mut Vec::new())
        {
            return Some(c);
        }
    }
    None
}

/// Every rule broken by the files `(module, source)`, in words.
fn violations(sources: &BTreeMap<String, String>) -> (Vec<String>, BTreeMap<String, BTreeSet<String>>) {
    let names: BTreeMap<String, PathBuf> = sources.keys().map(|k| (k.clone(), PathBuf::new())).collect();
    let mut problems = Vec::new();
    let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (module, src) in sources {
        let code = code_only(src);
        for line in super_outside_inline_modules(&code) {
            problems.push(format!(
                "{module}: line {line}: `super::` outside an inline module; name the module from `crate::`"
            ));
        }
        let lines = src.lines().count();
        if lines > MAX_LINES && !src.contains(&format!("longer than {MAX_LINES} lines because")) {
            problems.push(format!(
                "{module}: {lines} lines, over {MAX_LINES} without a comment saying why (`longer than {MAX_LINES} lines because …`)"
            ));
        }
        for path in crate_paths(&code) {
            let Some(to) = resolve(&path, &names) else {
                problems.push(format!("{module}: `crate::{path}` names no module of app/src"));
                continue;
            };
            if to == module || to.is_empty() {
                continue;
            }
            edges.entry(module.clone()).or_default().insert(to.to_owned());
        }
    }
    for (from, tos) in &edges {
        let ft = top(from);
        for to in tos {
            let tt = top(to);
            if ft == tt {
                continue;
            }
            match (layer_of(ft), layer_of(tt)) {
                (Some(a), Some(b)) if b < a => {}
                (Some(_), Some(_)) => problems.push(format!("{from} imports {to}: `{tt}` is not below `{ft}`")),
                _ => problems.push(format!("{from} imports {to}: `{ft}` or `{tt}` has no layer")),
            }
            if let Some((_, allowed)) = NARROW.iter().find(|(f, _)| *f == ft)
                && tt == "control"
                && !allowed.contains(&to.as_str())
            {
                problems.push(format!(
                    "{from} imports {to}: `{ft}` sees the control loop only through {allowed:?}"
                ));
            }
        }
    }
    if let Some(c) = find_cycle(&edges) {
        problems.push(format!("a circle of imports: {}", c.join(" -> ")));
    }
    (problems, edges)
}

fn app_sources() -> BTreeMap<String, String> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    modules(&src)
        .into_iter()
        .map(|(m, p)| (m, std::fs::read_to_string(p).unwrap()))
        .collect()
}

#[test]
fn app_imports_only_downward_and_has_no_circle() {
    let sources = app_sources();
    assert!(sources.len() > 40, "read every file of app/src: {}", sources.len());
    let (problems, edges) = violations(&sources);
    // the folder graph, for whoever runs this with --nocapture
    let mut folders: BTreeMap<(&str, &str), usize> = BTreeMap::new();
    for (from, tos) in &edges {
        for to in tos {
            if top(from) != top(to) {
                *folders.entry((top(from), top(to))).or_default() += 1;
            }
        }
    }
    println!("app/src folder imports (file edges):");
    for ((a, b), n) in &folders {
        println!("  {a:>9} -> {b:<9} {n}");
    }
    let n: usize = edges.values().map(BTreeSet::len).sum();
    println!("{} files, {n} file-to-file edges", sources.len());
    assert!(n > 100, "the scan found the imports: {n}");
    assert!(problems.is_empty(), "{} problems:\n{}", problems.len(), problems.join("\n"));
}

fn files(list: &[(&str, &str)]) -> BTreeMap<String, String> {
    list.iter().map(|(m, s)| ((*m).to_owned(), (*s).to_owned())).collect()
}

#[test]
fn the_checker_sees_a_circle_an_upward_edge_and_a_back_door() {
    // control::a <-> control::b: a circle inside one folder
    let (p, _) = violations(&files(&[
        ("control", ""),
        ("control::a", "use crate::control::b::X;"),
        ("control::b", "fn f() { crate::control::a::g() }"),
    ]));
    assert!(
        p.iter()
            .any(|l| l.starts_with("a circle of imports: control::a -> control::b -> control::a")),
        "{p:?}"
    );
    // control imports ui: upward
    let (p, _) = violations(&files(&[
        ("control::a", "use crate::ui::app::{ConsoleApp, self};"),
        ("ui::app", ""),
    ]));
    assert_eq!(p, ["control::a imports ui::app: `ui` is not below `control`"]);
    // ui reaching past the contract
    let (p, _) = violations(&files(&[
        ("ui::app", "use crate::control::{contract::Snapshot, controller::Controller};"),
        ("control::contract", ""),
        ("control::controller", ""),
    ]));
    assert_eq!(p.len(), 1, "{p:?}");
    assert!(p[0].contains("ui::app imports control::controller"));
    // a path in a comment or a string is no import; super:: outside a test module is refused
    let (p, e) = violations(&files(&[
        (
            "control::a",
            "// crate::ui::app\nconst S: &str = \"crate::ui::app\";\nfn f() {}\n#[cfg(test)]\nmod tests {\n    use super::*;\n}\n",
        ),
        ("control::b", "use super::a;\n"),
        ("ui::app", ""),
    ]));
    assert!(e.is_empty(), "{e:?}");
    assert_eq!(
        p,
        ["control::b: line 1: `super::` outside an inline module; name the module from `crate::`"]
    );
    // a long file without its reason
    let long = "fn f() {}\n".repeat(MAX_LINES + 1);
    let (p, _) = violations(&files(&[("cli::x", &long)]));
    assert!(p[0].contains("over 700"), "{p:?}");
    let with_reason = format!("// longer than 700 lines because it is a table\n{long}");
    assert!(violations(&files(&[("cli::x", &with_reason)])).0.is_empty());
}

//! The house's rules, checked on its source: every crate uses only crates of a lower
//! layer (no upward arrow, and no `*-proc` library uses another), the modules of a crate
//! import each other in no circle, and no source file of the product outgrows a screenful
//! of screens (800 lines without its tests).

use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The layers, lowest first. A crate may depend (normal, build or dev) only on crates of
/// a strictly lower layer, so crates of one layer never use each other. A crate missing
/// here fails the test: a new crate is given its place in the house.
const LAYERS: &[&[&str]] = &[
    &["shared-types"],
    &["wmr-runtime"],
    &[
        "planner-proc",
        "controller-proc",
        "plant-proc",
        "sensor-proc",
    ],
    &["wmr-sim"],
    &["wmr-record", "wmr-operator"],
    &["wmr-report"],
    &["wmr-live", "wmr-fleet", "wmr-ros2"],
    &["deploy"],
    &["wmr-bench"],
    &["wmr-tests"],
];

/// The longest source file of the product, not counting its `#[cfg(test)]` items.
const MAX_FILE_LINES: usize = 800;

/// `deploy/src`, the CLI and launcher, not counting its tests: the rooms below it hold
/// the rest.
const MAX_DEPLOY_LINES: usize = 12_000;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn layer_of(name: &str) -> Option<usize> {
    LAYERS.iter().position(|layer| layer.contains(&name))
}

/// The workspace's packages and, for each, the workspace packages it depends on (any kind).
fn workspace_graph() -> BTreeMap<String, (PathBuf, BTreeSet<String>)> {
    let out = std::process::Command::new(env!("CARGO"))
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(root())
        .output()
        .expect("cargo metadata runs");
    assert!(
        out.status.success(),
        "cargo metadata: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta: Value = serde_json::from_slice(&out.stdout).expect("cargo metadata prints JSON");
    let packages = meta["packages"].as_array().expect("packages");
    let names: BTreeSet<String> = packages
        .iter()
        .map(|p| p["name"].as_str().unwrap().to_string())
        .collect();
    packages
        .iter()
        .map(|p| {
            let name = p["name"].as_str().unwrap().to_string();
            let manifest = PathBuf::from(p["manifest_path"].as_str().unwrap());
            let deps = p["dependencies"]
                .as_array()
                .unwrap()
                .iter()
                .map(|d| d["name"].as_str().unwrap().to_string())
                .filter(|d| names.contains(d) && *d != name)
                .collect();
            (name, (manifest.parent().unwrap().to_path_buf(), deps))
        })
        .collect()
}

#[test]
fn every_crate_uses_only_crates_below_it() {
    let graph = workspace_graph();
    assert!(
        graph.len() >= 10,
        "the workspace's crates: {:?}",
        graph.keys()
    );
    let mut wrong = Vec::new();
    for (name, (_, deps)) in &graph {
        let Some(layer) = layer_of(name) else {
            wrong.push(format!("{name} has no layer in LAYERS"));
            continue;
        };
        for dep in deps {
            match layer_of(dep) {
                Some(l) if l < layer => {}
                _ => wrong.push(format!("{name} (layer {layer}) uses {dep}")),
            }
        }
    }
    assert!(
        wrong.is_empty(),
        "upward or sideways arrows:\n{}",
        wrong.join("\n")
    );
}

/// A source file's lines that are not inside a `#[cfg(test)]` item, with line comments
/// dropped.
fn product_lines(text: &str) -> Vec<&str> {
    let mut kept = Vec::new();
    let mut lines = text.lines().peekable();
    while let Some(line) = lines.next() {
        if line.trim_start().starts_with("#[cfg(test)]") {
            // Skip the item that follows: up to its matching closing brace, or its `;`.
            let mut depth = 0i64;
            let mut opened = false;
            for item in lines.by_ref() {
                depth += item.matches('{').count() as i64 - item.matches('}').count() as i64;
                opened |= item.contains('{');
                if (opened && depth <= 0) || (!opened && item.trim_end().ends_with(';')) {
                    break;
                }
            }
            continue;
        }
        kept.push(line);
    }
    kept
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The `src` files of every crate but the integration tests.
fn product_files() -> Vec<(String, PathBuf, Vec<PathBuf>)> {
    workspace_graph()
        .into_iter()
        .filter(|(name, _)| name != "wmr-tests")
        .map(|(name, (dir, _))| {
            let src = dir.join("src");
            let mut files = Vec::new();
            rust_files(&src, &mut files);
            files.sort();
            (name, src, files)
        })
        .collect()
}

#[test]
fn no_source_file_of_the_product_is_over_800_lines() {
    let mut long = Vec::new();
    let mut deploy = 0;
    let mut counted = 0;
    for (name, src, files) in product_files() {
        for file in files {
            let text = std::fs::read_to_string(&file).unwrap();
            let n = product_lines(&text).len();
            counted += 1;
            if n > MAX_FILE_LINES {
                long.push(format!("{}: {n} lines", file.display()));
            }
            if name == "deploy" && file.starts_with(&src) {
                deploy += n;
            }
        }
    }
    assert!(counted > 100, "only {counted} source files found");
    assert!(
        long.is_empty(),
        "over {MAX_FILE_LINES} lines:\n{}",
        long.join("\n")
    );
    assert!(
        deploy > 1000 && deploy < MAX_DEPLOY_LINES,
        "deploy/src holds {deploy} lines of non-test code (at most {MAX_DEPLOY_LINES})"
    );
}

/// The top-level module a file of `src` belongs to (`None` for the crate root and bins).
fn top_module(src: &Path, file: &Path) -> Option<String> {
    let rel = file.strip_prefix(src).ok()?;
    let first = rel.components().next()?.as_os_str().to_str()?.to_string();
    let name = first.strip_suffix(".rs").unwrap_or(&first).to_string();
    (!matches!(name.as_str(), "lib" | "main" | "bin")).then_some(name)
}

/// The top-level modules named as `crate::<module>` in `lines` (a `use crate::{a, b}`
/// group names each of its members).
fn modules_named(lines: &[&str]) -> BTreeSet<String> {
    let text: String = lines
        .iter()
        .filter(|l| !l.trim_start().starts_with("//"))
        .map(|l| format!("{l}\n"))
        .collect();
    let mut named = BTreeSet::new();
    let ident = |s: &str| -> String {
        s.chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect()
    };
    for (i, _) in text.match_indices("crate::") {
        let rest = &text[i + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            let end = group.find("};").unwrap_or(group.len());
            let mut depth = 0;
            let mut start = 0;
            for (j, c) in group[..end].char_indices() {
                match c {
                    '{' => depth += 1,
                    '}' => depth -= 1,
                    ',' if depth == 0 => {
                        named.insert(ident(group[start..j].trim()));
                        start = j + 1;
                    }
                    _ => {}
                }
            }
            named.insert(ident(group[start..end].trim()));
        } else {
            named.insert(ident(rest));
        }
    }
    named.retain(|m| !m.is_empty() && m != "self");
    named
}

/// A circle in `graph`, as the modules along it, if there is one.
fn find_circle(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        node: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        path: &mut Vec<String>,
        done: &mut BTreeSet<String>,
    ) -> Option<Vec<String>> {
        if let Some(at) = path.iter().position(|p| p == node) {
            let mut circle = path[at..].to_vec();
            circle.push(node.to_string());
            return Some(circle);
        }
        if done.contains(node) {
            return None;
        }
        path.push(node.to_string());
        for next in graph.get(node).into_iter().flatten() {
            if let Some(c) = visit(next, graph, path, done) {
                return Some(c);
            }
        }
        path.pop();
        done.insert(node.to_string());
        None
    }
    let mut done = BTreeSet::new();
    graph
        .keys()
        .find_map(|node| visit(node, graph, &mut Vec::new(), &mut done))
}

#[test]
fn the_modules_of_a_crate_import_each_other_in_no_circle() {
    let mut circles = Vec::new();
    for (name, src, files) in product_files() {
        let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        for file in &files {
            let Some(module) = top_module(&src, file) else {
                continue;
            };
            let text = std::fs::read_to_string(file).unwrap();
            let uses = modules_named(&product_lines(&text));
            let entry = graph.entry(module.clone()).or_default();
            entry.extend(uses.into_iter().filter(|m| *m != module));
        }
        let modules: BTreeSet<String> = graph.keys().cloned().collect();
        for uses in graph.values_mut() {
            uses.retain(|m| modules.contains(m));
        }
        if let Some(circle) = find_circle(&graph) {
            circles.push(format!("{name}: {}", circle.join(" -> ")));
        }
    }
    assert!(
        circles.is_empty(),
        "import circles:\n{}",
        circles.join("\n")
    );
}

#[test]
fn the_circle_finder_finds_a_circle_and_the_reader_reads_groups() {
    let lines = [
        "use crate::a::X;",
        "use crate::{b::Y, c, d::{E, F}};",
        "// crate::commented",
        "let z = crate::e::f();",
    ];
    let named = modules_named(&lines);
    let expected: BTreeSet<String> = ["a", "b", "c", "d", "e"].map(String::from).into();
    assert_eq!(named, expected);

    let text = "fn a() {}\n#[cfg(test)]\nmod tests {\n    fn b() {\n    }\n}\nfn c() {}\n";
    assert_eq!(product_lines(text), vec!["fn a() {}", "fn c() {}"]);

    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    graph.insert("a".into(), ["b".to_string()].into());
    graph.insert("b".into(), ["c".to_string()].into());
    graph.insert("c".into(), BTreeSet::new());
    assert_eq!(find_circle(&graph), None);
    graph.get_mut("c").unwrap().insert("a".into());
    assert_eq!(
        find_circle(&graph),
        Some(
            vec!["a", "b", "c", "a"]
                .into_iter()
                .map(String::from)
                .collect()
        )
    );
}

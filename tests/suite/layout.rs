//! The repository's layout promises: every relative link in the docs resolves, no adapter
//! imports its own cases (the registry pairs them), and nothing points outside the
//! repository.

use std::fs;
use std::path::{Path, PathBuf};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Every file below `dir` whose name ends with `ext`, in sorted order.
fn files(dir: &Path, ext: &str) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = fs::read_dir(&d) else {
            continue;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.to_string_lossy().ends_with(ext) {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

/// The targets of the Markdown links `[text](target)` in `text`.
fn link_targets(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find("](") {
        rest = &rest[i + 2..];
        if let Some(j) = rest.find(')') {
            out.push(rest[..j].to_string());
            rest = &rest[j..];
        }
    }
    out
}

#[test]
fn every_relative_link_in_readme_and_spec_resolves() {
    let mut docs = files(&root().join("spec"), ".md");
    docs.push(root().join("README.md"));
    let mut broken = Vec::new();
    for doc in &docs {
        let text = fs::read_to_string(doc).unwrap();
        for target in link_targets(&text) {
            if target.contains("://") || target.starts_with('#') || target.starts_with("mailto:") {
                continue;
            }
            let path = target.split('#').next().unwrap();
            let resolved = doc.parent().unwrap().join(path);
            if !resolved.exists() {
                broken.push(format!("{}: {target}", doc.display()));
            }
        }
    }
    assert!(broken.is_empty(), "broken links:\n{}", broken.join("\n"));
}

#[test]
fn no_adapter_imports_its_cases() {
    let mut offenders = Vec::new();
    for f in files(&root().join("src"), "op.rs") {
        let text = fs::read_to_string(&f).unwrap();
        if text.contains("cases::") {
            offenders.push(f.display().to_string());
        }
    }
    assert!(
        offenders.is_empty(),
        "these adapters name their cases (the registry pairs them instead): {offenders:?}"
    );
}

#[test]
fn the_repository_does_not_point_at_files_it_does_not_have() {
    let mut texts = files(&root().join("spec"), ".md");
    texts.push(root().join("README.md"));
    texts.extend(files(&root().join("src"), ".rs"));
    texts.extend(files(&root().join("python"), ".py"));
    let needle = ["..", "/shared"].concat();
    let mut offenders = Vec::new();
    for f in texts {
        if fs::read_to_string(&f).unwrap().contains(&needle) {
            offenders.push(f.display().to_string());
        }
    }
    assert!(
        offenders.is_empty(),
        "cite spec/sources.md instead of {needle}: {offenders:?}"
    );
}

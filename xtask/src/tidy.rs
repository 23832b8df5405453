//! `cargo xtask tidy`: what review would otherwise have to remember. Every source file opens with a
//! `//!` doc line; ARCHITECTURE.md's code map names every crate and module that exists and none that
//! does not; the docs link nothing outside the repository; and the dependency tree keeps its layers
//! (the flight crate never links the simulator or the web server, OpenCV and ONNX Runtime reach only
//! their crates).

use anyhow::{Context, Result, bail};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The crates of the code map: section heading folder and package name.
const CRATES: [(&str, &str); 8] = [
    ("core", "talus-core"),
    ("companion/data", "talus-data"),
    ("companion/measure", "talus-measure"),
    ("companion/stereo", "talus-stereo"),
    ("companion/fly", "talus-fly"),
    ("companion/sim", "talus-sim"),
    ("companion/office", "talus-office"),
    ("companion/talus", "talus"),
];

/// Runs every check from the workspace root; fails listing every problem found.
pub fn tidy(root: &Path) -> Result<()> {
    let mut problems = Vec::new();
    module_docs(root, &mut problems)?;
    code_map(root, &mut problems)?;
    links(root, &mut problems)?;
    layers(&mut problems)?;
    if !problems.is_empty() {
        bail!("tidy: {} problem(s):\n  {}", problems.len(), problems.join("\n  "));
    }
    println!("tidy: module docs, code map, links and layers are in order");
    Ok(())
}

fn rs_files(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    if !dir.is_dir() {
        return Ok(());
    }
    for e in std::fs::read_dir(dir).with_context(|| format!("listing {}", dir.display()))? {
        let p = e?.path();
        if p.is_dir() && p.file_name().is_some_and(|n| n != "target") && !p.ends_with("tests/data") {
            rs_files(&p, out)?;
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
    Ok(())
}

fn module_docs(root: &Path, problems: &mut Vec<String>) -> Result<()> {
    let mut files = Vec::new();
    for d in ["core", "companion", "xtask", "tests", "hil"] {
        rs_files(&root.join(d), &mut files)?;
    }
    for f in files {
        let text = std::fs::read_to_string(&f)?;
        if !text.trim_start().starts_with("//!") {
            problems.push(format!("{}: does not open with a //! line saying what it is", rel(root, &f)));
        }
    }
    Ok(())
}

/// A crate's modules by their path (`detect::layout`), from its `src/` files.
fn modules(src: &Path) -> Result<BTreeSet<String>> {
    let mut files = Vec::new();
    rs_files(src, &mut files)?;
    let mut out = BTreeSet::new();
    for f in files {
        let r = f.strip_prefix(src)?.with_extension("");
        let parts: Vec<String> = r.iter().map(|c| c.to_string_lossy().into_owned()).collect();
        let parts: Vec<&str> = parts.iter().map(String::as_str).filter(|p| *p != "mod").collect();
        match parts.as_slice() {
            ["lib"] => {}
            p => {
                out.insert(p.join("::"));
            }
        }
    }
    Ok(out)
}

fn code_map(root: &Path, problems: &mut Vec<String>) -> Result<()> {
    let arch = std::fs::read_to_string(root.join("ARCHITECTURE.md")).context("ARCHITECTURE.md")?;
    for (dir, package) in CRATES {
        let heading = format!("### `{dir}/` ({package}");
        let Some(at) = arch.find(&heading) else {
            problems.push(format!("ARCHITECTURE.md: no section `{heading}...)` for crate {package}"));
            continue;
        };
        let rest = &arch[at + heading.len()..];
        let section = &rest[..rest.find("\n### ").or_else(|| rest.find("\n## ")).unwrap_or(rest.len())];
        let named: BTreeSet<String> = section
            .lines()
            .filter_map(|l| l.strip_prefix("- `"))
            .filter_map(|l| l.split_once('`').map(|(name, _)| name.to_string()))
            .collect();
        let have = modules(&root.join(dir).join("src"))?;
        for m in have.difference(&named.iter().filter(|n| !n.contains('/')).cloned().collect()) {
            problems.push(format!("ARCHITECTURE.md: {package} has module `{m}`, the code map does not name it"));
        }
        for n in &named {
            let exists = if n.contains('/') { root.join(dir).join(n).exists() } else { have.contains(n) };
            if !exists {
                problems.push(format!("ARCHITECTURE.md: the code map names `{n}` in {package}, which does not exist"));
            }
        }
    }
    Ok(())
}

fn links(root: &Path, problems: &mut Vec<String>) -> Result<()> {
    let mut docs = vec![root.join("README.md"), root.join("ARCHITECTURE.md"), root.join("hil/README.md")];
    if let Ok(rd) = std::fs::read_dir(root.join("docs")) {
        for e in rd {
            let p = e?.path();
            if p.extension().is_some_and(|x| x == "md") {
                docs.push(p);
            }
        }
    }
    let root_abs = root.canonicalize()?;
    for d in docs {
        let Ok(text) = std::fs::read_to_string(&d) else { continue };
        let name = rel(root, &d);
        if text.contains("../shared") {
            problems.push(format!("{name}: points into ../shared, which users do not have"));
        }
        let mut rest = text.as_str();
        while let Some(i) = rest.find("](") {
            rest = &rest[i + 2..];
            let Some(end) = rest.find(')') else { break };
            let target = rest[..end].split('#').next().unwrap_or("");
            if target.is_empty() {
                continue;
            }
            if target.contains("://") || target.starts_with("mailto:") {
                problems.push(format!("{name}: links outside the repository ({target})"));
                continue;
            }
            let p = d.parent().unwrap_or(root).join(target);
            match p.canonicalize() {
                Ok(c) if c.starts_with(&root_abs) => {}
                Ok(_) => problems.push(format!("{name}: links outside the repository ({target})")),
                Err(_) => problems.push(format!("{name}: links to {target}, which does not exist")),
            }
        }
    }
    Ok(())
}

/// Packages in `cargo tree -p <package>` (normal dependencies, all features of the package).
fn tree(package: &str) -> Result<String> {
    let out = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
        .args(["tree", "-p", package, "-e", "normal", "--prefix", "none", "--all-features"])
        .output()
        .context("running cargo tree")?;
    if !out.status.success() {
        bail!("cargo tree -p {package}: {}", String::from_utf8_lossy(&out.stderr));
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

fn layers(problems: &mut Vec<String>) -> Result<()> {
    let has = |t: &str, krate: &str| t.lines().any(|l| l.split_whitespace().next() == Some(krate));
    // The flight code never links the web server; the dashboard never links the flight code.
    let rules: [(&str, &[&str]); 6] = [
        ("talus-core", &["talus-data", "talus-measure", "talus-stereo", "talus-fly", "talus-sim", "mavlink"]),
        ("talus-data", &["talus-measure", "talus-stereo", "talus-fly", "talus-sim", "talus-office", "opencv", "ort"]),
        ("talus-measure", &["talus-stereo", "talus-fly", "talus-sim", "talus-office", "opencv", "tiny_http"]),
        ("talus-stereo", &["talus-measure", "talus-fly", "talus-sim", "talus-office", "ort"]),
        ("talus-fly", &["talus-sim", "talus-stereo", "talus-office", "tiny_http", "opencv", "ort"]),
        ("talus-office", &["talus-fly", "talus-sim", "talus-stereo", "opencv", "ort"]),
    ];
    for (package, never) in rules {
        let t = tree(package)?;
        for n in never {
            if has(&t, n) {
                problems.push(format!("cargo tree -p {package} reaches {n}: a lower layer must not depend on it"));
            }
        }
    }
    Ok(())
}

fn rel(root: &Path, p: &Path) -> String {
    p.strip_prefix(root).unwrap_or(p).display().to_string()
}

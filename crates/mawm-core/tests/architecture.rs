//! The architecture stays as documented: no import circle between the crate's modules.
//!
//! Each source file is a module; file A depends on file B when A names an item that B defines
//! (through a `use`, or a path in code). A re-export (`pub use`) is followed to the file that
//! defines the item, so a folder's `mod.rs` that only gathers its children is no part of a
//! circle; test code (`#[cfg(test)]`) may use anything and is left out.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use syn::visit::Visit;

/// One module: the file it lives in, what it re-exports and every name its `use` items bind
/// (name → absolute path).
struct Module {
    file: usize,
    reexports: HashMap<String, Vec<String>>,
    bindings: HashMap<String, Vec<String>>,
}

/// What one file names: the paths of its private `use` items (absolute) and of its code (as
/// written, with the module they are written in).
struct FileRefs {
    name: String,
    uses: Vec<Vec<String>>,
    code: Vec<(Vec<String>, Vec<String>)>,
}

fn is_test(attrs: &[syn::Attribute]) -> bool {
    attrs.iter().any(|a| {
        a.path().is_ident("cfg") && {
            let mut test = false;
            let _ = a.parse_nested_meta(|m| {
                test |= m.path.is_ident("test");
                Ok(())
            });
            test
        }
    })
}

/// `self`, `super` and `crate` made absolute against the module `here`, and a path from a
/// lower-case name as if from `self` (a child module; another crate's path then resolves to
/// `here` itself, which is no edge); `None` for paths from a type or value.
fn absolute(here: &[String], segs: &[String]) -> Option<Vec<String>> {
    let mut out: Vec<String>;
    let mut rest = segs;
    match segs.first().map(String::as_str) {
        Some("crate") => {
            out = Vec::new();
            rest = &segs[1..];
        }
        Some("self") => {
            out = here.to_vec();
            rest = &segs[1..];
        }
        Some("super") => {
            out = here.to_vec();
            while rest.first().map(String::as_str) == Some("super") {
                out.pop()?;
                rest = &rest[1..];
            }
        }
        // A path from a name in scope: the module's own child modules (`use loss::X` in a
        // `mod.rs`); `resolve` keeps it only if that child exists.
        Some(first) if first.chars().next().is_some_and(|c| c.is_ascii_lowercase()) => {
            out = here.to_vec();
        }
        _ => return None,
    }
    out.extend(rest.iter().filter(|s| s.as_str() != "self").cloned());
    Some(out)
}

/// Every path of a use tree (with its `as` renames dropped), each with the name it binds.
fn flatten(
    prefix: &mut Vec<String>,
    tree: &syn::UseTree,
    out: &mut Vec<(Vec<String>, Option<String>)>,
) {
    match tree {
        syn::UseTree::Path(p) => {
            prefix.push(p.ident.to_string());
            flatten(prefix, &p.tree, out);
            prefix.pop();
        }
        syn::UseTree::Name(n) => {
            let name = n.ident.to_string();
            let mut path = prefix.clone();
            path.push(name.clone());
            let bound = if name == "self" {
                prefix.last().cloned()
            } else {
                Some(name)
            };
            out.push((path, bound));
        }
        syn::UseTree::Rename(r) => {
            let mut path = prefix.clone();
            path.push(r.ident.to_string());
            out.push((path, Some(r.rename.to_string())));
        }
        syn::UseTree::Glob(_) => out.push((prefix.clone(), None)),
        syn::UseTree::Group(g) => {
            for t in &g.items {
                flatten(prefix, t, out);
            }
        }
    }
}

/// Collects the paths in code (not in `use` items, not in test code).
struct Paths<'a> {
    out: &'a mut Vec<Vec<String>>,
}

impl<'ast> Visit<'ast> for Paths<'_> {
    fn visit_path(&mut self, p: &'ast syn::Path) {
        self.out
            .push(p.segments.iter().map(|s| s.ident.to_string()).collect());
        syn::visit::visit_path(self, p);
    }
    fn visit_item_use(&mut self, _: &'ast syn::ItemUse) {}
    fn visit_item_mod(&mut self, _: &'ast syn::ItemMod) {}
    fn visit_attribute(&mut self, _: &'ast syn::Attribute) {}
    // `pub(super)` names no item.
    fn visit_visibility(&mut self, _: &'ast syn::Visibility) {}
    fn visit_macro(&mut self, m: &'ast syn::Macro) {
        // Paths inside macro calls (`format!`, `matches!`, `vec!`) are token streams; read
        // the `a::b` runs out of them.
        let mut segs: Vec<String> = Vec::new();
        let flush = |segs: &mut Vec<String>, out: &mut Vec<Vec<String>>| {
            if segs.len() > 1 {
                out.push(std::mem::take(segs));
            }
            segs.clear();
        };
        let mut last_colon = false;
        for tt in m.tokens.clone() {
            match tt {
                proc_macro2::TokenTree::Ident(i) => {
                    if !last_colon {
                        flush(&mut segs, self.out);
                    }
                    segs.push(i.to_string());
                    last_colon = false;
                }
                proc_macro2::TokenTree::Punct(p) if p.as_char() == ':' => last_colon = true,
                _ => {
                    flush(&mut segs, self.out);
                    last_colon = false;
                }
            }
        }
        flush(&mut segs, self.out);
    }
}

struct Crate {
    src: PathBuf,
    files: Vec<FileRefs>,
    modules: BTreeMap<Vec<String>, Module>,
}

impl Crate {
    fn load(src: &Path) -> Crate {
        let mut c = Crate {
            src: src.to_path_buf(),
            files: Vec::new(),
            modules: BTreeMap::new(),
        };
        c.load_file(&src.join("lib.rs"), Vec::new());
        c
    }

    fn load_file(&mut self, path: &Path, module: Vec<String>) {
        let text =
            std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let ast = syn::parse_file(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let name = path
            .strip_prefix(&self.src)
            .unwrap_or(path)
            .display()
            .to_string();
        let file = self.files.len();
        self.files.push(FileRefs {
            name,
            uses: Vec::new(),
            code: Vec::new(),
        });
        // A file `a.rs` keeps its children in `a/`; `a/mod.rs` and `lib.rs` beside them.
        let stem = path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or_default();
        let dir = match stem {
            "mod" | "lib" => path.parent().map(Path::to_path_buf).unwrap_or_default(),
            _ => path.with_extension(""),
        };
        self.load_items(&ast.items, module, file, &dir);
    }

    fn load_items(&mut self, items: &[syn::Item], module: Vec<String>, file: usize, dir: &Path) {
        self.modules.entry(module.clone()).or_insert(Module {
            file,
            reexports: HashMap::new(),
            bindings: HashMap::new(),
        });
        let mut uses = Vec::new();
        let mut code = Vec::new();
        for item in items {
            match item {
                syn::Item::Mod(m) if is_test(&m.attrs) => {}
                syn::Item::Mod(m) => {
                    let mut child = module.clone();
                    child.push(m.ident.to_string());
                    match &m.content {
                        Some((_, inner)) => {
                            let inner_dir = dir.join(m.ident.to_string());
                            self.load_items(inner, child, file, &inner_dir)
                        }
                        None => {
                            let flat = dir.join(format!("{}.rs", m.ident));
                            let nested = dir.join(m.ident.to_string()).join("mod.rs");
                            let path = if flat.exists() { flat } else { nested };
                            self.load_file(&path, child);
                        }
                    }
                }
                syn::Item::Use(u) if is_test(&u.attrs) => {}
                syn::Item::Use(u) => {
                    let mut paths = Vec::new();
                    flatten(&mut Vec::new(), &u.tree, &mut paths);
                    let public = !matches!(u.vis, syn::Visibility::Inherited);
                    for (path, bound) in paths {
                        let Some(abs) = absolute(&module, &path) else {
                            continue;
                        };
                        if let (Some(name), Some(m)) =
                            (bound.clone(), self.modules.get_mut(&module))
                        {
                            m.bindings.insert(name.clone(), abs.clone());
                            if public {
                                m.reexports.insert(name, abs.clone());
                            }
                        }
                        if !public || bound.is_none() {
                            uses.push(abs);
                        }
                    }
                }
                other => {
                    if has_test_attr(other) {
                        continue;
                    }
                    let mut raw = Vec::new();
                    Paths { out: &mut raw }.visit_item(other);
                    code.extend(raw.into_iter().map(|p| (module.clone(), p)));
                }
            }
        }
        self.files[file].uses.extend(uses);
        self.files[file].code.extend(code);
    }

    /// A path written in `module`'s code made absolute: through the names its `use` items
    /// bind, else as [`absolute`] does.
    fn absolute_in(&self, module: &[String], segs: &[String]) -> Option<Vec<String>> {
        let first = segs.first()?;
        if let Some(bound) = self.modules.get(module).and_then(|m| m.bindings.get(first)) {
            let mut out = bound.clone();
            out.extend_from_slice(&segs[1..]);
            return Some(out);
        }
        absolute(module, segs)
    }

    /// The file that defines what `path` names: the longest prefix that is a module, following
    /// re-exports.
    fn resolve(&self, path: &[String]) -> Option<usize> {
        let mut path = path.to_vec();
        for _ in 0..32 {
            let n = (0..=path.len())
                .rev()
                .find(|&n| self.modules.contains_key(&path[..n]))?;
            let module = &self.modules[&path[..n]];
            match path.get(n).and_then(|name| module.reexports.get(name)) {
                Some(target) if target.as_slice() != path.as_slice() => {
                    let mut next = target.clone();
                    next.extend_from_slice(&path[n + 1..]);
                    path = next;
                }
                _ => return Some(module.file),
            }
        }
        None
    }
}

fn has_test_attr(item: &syn::Item) -> bool {
    let attrs = match item {
        syn::Item::Fn(i) => &i.attrs,
        syn::Item::Impl(i) => &i.attrs,
        syn::Item::Const(i) => &i.attrs,
        syn::Item::Static(i) => &i.attrs,
        syn::Item::Struct(i) => &i.attrs,
        syn::Item::Enum(i) => &i.attrs,
        syn::Item::Trait(i) => &i.attrs,
        syn::Item::Type(i) => &i.attrs,
        syn::Item::Macro(i) => &i.attrs,
        _ => return false,
    };
    is_test(attrs)
}

/// Strongly connected components with more than one file (Tarjan).
fn circles(edges: &[BTreeSet<usize>]) -> Vec<Vec<usize>> {
    struct T<'a> {
        edges: &'a [BTreeSet<usize>],
        index: Vec<Option<usize>>,
        low: Vec<usize>,
        stack: Vec<usize>,
        on: Vec<bool>,
        next: usize,
        out: Vec<Vec<usize>>,
    }
    fn visit(t: &mut T, v: usize) {
        t.index[v] = Some(t.next);
        t.low[v] = t.next;
        t.next += 1;
        t.stack.push(v);
        t.on[v] = true;
        for &w in t.edges[v].clone().iter() {
            match t.index[w] {
                None => {
                    visit(t, w);
                    t.low[v] = t.low[v].min(t.low[w]);
                }
                Some(i) if t.on[w] => t.low[v] = t.low[v].min(i),
                _ => {}
            }
        }
        if Some(t.low[v]) == t.index[v] {
            let mut comp = Vec::new();
            while let Some(w) = t.stack.pop() {
                t.on[w] = false;
                comp.push(w);
                if w == v {
                    break;
                }
            }
            if comp.len() > 1 {
                t.out.push(comp);
            }
        }
    }
    let n = edges.len();
    let mut t = T {
        edges,
        index: vec![None; n],
        low: vec![0; n],
        stack: Vec::new(),
        on: vec![false; n],
        next: 0,
        out: Vec::new(),
    };
    for v in 0..n {
        if t.index[v].is_none() {
            visit(&mut t, v);
        }
    }
    t.out
}

/// The circles among `src`'s files, by file name, with a report of the edges in each.
fn analyse(src: &Path) -> (usize, Vec<Vec<String>>, String) {
    let c = Crate::load(src);
    let n = c.files.len();
    let mut edges = vec![BTreeSet::new(); n];
    let mut why: BTreeMap<(usize, usize), String> = BTreeMap::new();
    for (a, f) in c.files.iter().enumerate() {
        let code = f.code.iter().filter_map(|(m, p)| c.absolute_in(m, p));
        for r in f.uses.iter().cloned().chain(code) {
            if let Some(b) = c.resolve(&r) {
                // The crate root only gathers; every file may name what it re-exports.
                if b != a && b != 0 {
                    edges[a].insert(b);
                    why.entry((a, b)).or_insert_with(|| r.join("::"));
                }
            }
        }
    }
    let mut names = Vec::new();
    let mut report = String::new();
    for comp in circles(&edges) {
        let set: BTreeSet<usize> = comp.iter().copied().collect();
        let mut files: Vec<String> = comp.iter().map(|&i| c.files[i].name.clone()).collect();
        files.sort();
        report.push_str(&format!(
            "circle of {} files: {}\n",
            comp.len(),
            files.join(", ")
        ));
        for &a in &set {
            for &b in edges[a].intersection(&set) {
                let (fa, fb) = (&c.files[a].name, &c.files[b].name);
                report.push_str(&format!("  {fa} -> {fb}  (crate::{})\n", why[&(a, b)]));
            }
        }
        names.push(files);
    }
    (n, names, report)
}

#[test]
fn no_import_circle_between_modules() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let (n, found, report) = analyse(&src);
    assert!(
        n > 40,
        "found only {n} source files under {}",
        src.display()
    );
    assert!(
        found.is_empty(),
        "import circles in mawm-core/src:\n{report}"
    );
}

/// The checker itself: a planted circle is found (through a use, a path in code, a path in a
/// macro and a re-export), and a folder whose `mod.rs` only re-exports is none.
#[test]
fn the_checker_finds_a_planted_circle() {
    let dir = tempfile::tempdir().expect("temporary directory");
    let write = |name: &str, text: &str| {
        let path = dir.path().join(name);
        std::fs::create_dir_all(path.parent().expect("parent")).expect("mkdir");
        std::fs::write(path, text).expect("write");
    };
    write("lib.rs", "pub mod a;\npub mod b;\npub mod c;\npub mod f;\n");
    write("a.rs", "use crate::f::B;\npub struct A(pub B);\n");
    write("f/mod.rs", "mod b2;\npub use b2::B;\n");
    write(
        "f/b2.rs",
        "pub struct B;\nfn g() -> usize { std::mem::size_of::<crate::c::C>() }\n",
    );
    write(
        "c.rs",
        "pub struct C;\nfn h() { let _ = format!(\"{}\", crate::a::A::NAME); }\n",
    );
    write(
        "b.rs",
        "pub struct Lone;\n#[cfg(test)]\nmod tests { use crate::a::A; }\n",
    );
    let (_, found, report) = analyse(dir.path());
    assert_eq!(
        found,
        vec![vec!["a.rs".to_string(), "c.rs".into(), "f/b2.rs".into()]],
        "{report}"
    );
    // Without the macro's path there is no circle: the facade `f/mod.rs` is in none.
    write("c.rs", "pub struct C;\n");
    let (_, found, report) = analyse(dir.path());
    assert!(found.is_empty(), "{report}");
}

/// Every path that the README's layout table names exists: a row's first path from the
/// repository's root, the other paths of its first cell beside that one (or from the root if
/// they name a folder), and the files its
/// description names under one of its paths or a folder above them.
#[test]
fn the_readme_layout_names_only_paths_that_exist() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let root = root.canonicalize().expect("the repository root");
    let readme = std::fs::read_to_string(root.join("README.md")).expect("README.md");
    let start = readme
        .find("\n## Layout")
        .expect("README has a Layout section");
    let section = &readme[start + 1..];
    let end = section[3..].find("\n## ").map_or(section.len(), |i| i + 3);
    let ticked = |cell: &str| -> Vec<String> {
        cell.split('`')
            .skip(1)
            .step_by(2)
            .map(str::to_string)
            .collect()
    };
    let (mut named, mut missing) = (0, Vec::new());
    for row in section[..end].lines().filter(|l| l.starts_with("| `")) {
        let cells: Vec<&str> = row.split('|').map(str::trim).collect();
        let firsts = ticked(cells[1]);
        let Some(first) = firsts.first() else {
            continue;
        };
        let first = root.join(first.trim_end_matches('/'));
        let beside = first
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| root.clone());
        let mut bases = vec![first.clone()];
        for p in &firsts[1..] {
            let p = p.trim_end_matches('/');
            // A path with a folder in it is from the root, a bare name beside the first.
            bases.push(if p.contains('/') {
                root.join(p)
            } else {
                beside.join(p)
            });
        }
        for b in &bases {
            named += 1;
            if !b.exists() {
                missing.push(b.display().to_string());
            }
        }
        for p in ticked(cells[2])
            .iter()
            .filter(|p| p.ends_with(".rs") || p.ends_with('/'))
        {
            named += 1;
            let found = bases.iter().any(|b| {
                b.ancestors()
                    .take_while(|a| a.starts_with(&root))
                    .any(|a| a.join(p).exists())
            });
            if !found {
                missing.push(format!("{p} (in the row of {})", cells[1]));
            }
        }
    }
    assert!(named > 30, "the layout table names only {named} paths");
    // The README is for users; measurements and the full reference live in docs/.
    assert!(
        readme.len() <= 12 * 1024,
        "README.md is {} bytes, over 12 KB",
        readme.len()
    );
    assert!(
        missing.is_empty(),
        "README's layout table names paths that do not exist: {missing:?}"
    );
}

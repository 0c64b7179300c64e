//! The generator of the C header of the wire contract, `protocol/include/rtarm_protocol.h`.
//!
//! ```text
//! cargo run -p xtask -- c-header           # writes the header
//! cargo run -p xtask -- c-header --check   # exit 1, naming the first differing line, when stale
//! ```
//!
//! `cargo test -p rtarm-protocol --test c_header` fails while the checked-in header differs
//! from [`generate`]'s output, and compiles the header with a C and a C++ compiler against the
//! layout Rust computes.
//!
//! Why the generator is more than `cbindgen --config cbindgen.toml`: cbindgen has one
//! namespace for all items and drops the path of a module, so `state_status::SHUTDOWN` and
//! `command_flags::SHUTDOWN` would both be `SHUTDOWN` and one of them would be lost
//! ("Conflicting name for constant"). So the generator reads the crate's source with syn and
//! runs cbindgen once per namespace: once per inline constants module (prefix
//! `RTARM_<MODULE>_`), once for the crate root's constants (prefix `RTARM_`) and once for the
//! `#[repr(C)]` types (prefix `rtarm_`, which also writes the banner, the include guard and
//! the includes, and takes the constants as its `after_includes`). cbindgen skips string
//! constants (`&str`, `[&str; N]`, as `gain::NAMES`); the generator writes those itself, as a
//! string literal or a brace initializer macro. Any other constant cbindgen skips (it does,
//! silently, e.g. for `usize::MAX`) makes the C check fail to compile.
//!
//! The constants of `fault_code` are not in the source as items (a macro declares them with
//! [`Fault`]): the generator takes them from [`Fault::ALL`], with [`Fault::const_name`],
//! [`Fault::code`] and [`Fault::doc`], and puts them where `pub mod fault_code` is.

use anyhow::{bail, ensure, Context as _, Result};
use cbindgen::{Builder, Config, ItemType};
use quote::{format_ident, quote};
use rtarm_protocol::{Fault, PROTOCOL_VERSION};
use std::fmt::{self, Write as _};
use std::fs;
use std::path::{Path, PathBuf};

/// The command that regenerates the header.
pub const REGENERATE_COMMAND: &str = "cargo run -p xtask -- c-header";

/// The module whose constants are [`Fault::ALL`].
const FAULT_MODULE: &str = "fault_code";

/// `protocol/include/rtarm_protocol.h` below `workspace_root`.
pub fn header_path(workspace_root: &Path) -> PathBuf {
    workspace_root.join("protocol/include/rtarm_protocol.h")
}

/// The header as it should be: generated from `protocol/src` and `protocol/cbindgen.toml`
/// below `workspace_root`.
pub fn generate(workspace_root: &Path) -> Result<String> {
    let protocol = workspace_root.join("protocol");
    let krate = Crate::read(&protocol.join("src"))?;
    render(&krate, &protocol.join("cbindgen.toml"))
}

/// What the generator puts into the header: the wire types and the constants it found.
pub struct Contract {
    /// The `#[repr(C)]` types, in source order, each with its fields.
    pub types: Vec<(String, Vec<String>)>,
    /// The constants, as `NAME` / `module::NAME`.
    pub constants: Vec<String>,
}

/// The types and constants [`generate`] puts into the header.
pub fn contract(workspace_root: &Path) -> Result<Contract> {
    let krate = Crate::read(&workspace_root.join("protocol/src"))?;
    Ok(Contract {
        types: krate
            .types
            .iter()
            .map(|t| (t.name.clone(), t.fields.clone()))
            .collect(),
        constants: krate
            .namespaces
            .iter()
            .flat_map(|ns| {
                ns.consts
                    .iter()
                    .map(|c| rust_path(&ns.path, &c.ident.to_string()))
            })
            .collect(),
    })
}

/// Writes the header if it is missing or differs; true when it wrote it.
pub fn write(workspace_root: &Path) -> Result<bool> {
    let generated = generate(workspace_root)?;
    let path = header_path(workspace_root);
    if fs::read_to_string(&path).ok().as_deref() == Some(generated.as_str()) {
        return Ok(false);
    }
    let dir = path.parent().expect("the header path has a directory");
    fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    fs::write(&path, generated).with_context(|| format!("writing {}", path.display()))?;
    Ok(true)
}

/// Fails, naming the first differing line, when the checked-in header is missing or is not
/// what [`generate`] makes.
pub fn check(workspace_root: &Path) -> Result<()> {
    let generated = generate(workspace_root)?;
    let path = header_path(workspace_root);
    let current = fs::read_to_string(&path).with_context(|| {
        format!(
            "reading {}; generate it with `{REGENERATE_COMMAND}`",
            path.display()
        )
    })?;
    if let Some(difference) = first_difference(&current, &generated) {
        bail!(
            "{} is stale: it is not what cbindgen generates from protocol/src and \
             protocol/cbindgen.toml ({difference}). Regenerate it with `{REGENERATE_COMMAND}` \
             and commit it.",
            path.display()
        );
    }
    Ok(())
}

/// The first line where two texts differ.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Difference {
    /// 1-based.
    pub line: usize,
    /// That line of the first text, `<end of file>` past its end.
    pub old: String,
    /// That line of the second text.
    pub new: String,
}

impl fmt::Display for Difference {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.old == self.new {
            return write!(
                f,
                "they differ only in the final newline, line {}",
                self.line
            );
        }
        write!(
            f,
            "first difference at line {}:\n  checked in: {:?}\n  generated:  {:?}",
            self.line, self.old, self.new
        )
    }
}

/// `None` when `old == new`; else the first line that differs (`old` is the checked-in
/// text, `new` the generated one).
pub fn first_difference(old: &str, new: &str) -> Option<Difference> {
    if old == new {
        return None;
    }
    let (mut old_lines, mut new_lines) = (old.lines(), new.lines());
    for line in 1.. {
        let (a, b) = (old_lines.next(), new_lines.next());
        if a.is_some() && a == b {
            continue;
        }
        let text = |l: Option<&str>| l.unwrap_or("<end of file>").to_string();
        return Some(Difference {
            line,
            old: text(a),
            new: text(b),
        });
    }
    unreachable!()
}

// ---------------------------------------------------------------------------------------------
// Reading the crate.
// ---------------------------------------------------------------------------------------------

/// The public API of the crate as the header sees it.
struct Crate {
    /// `[0]` is the crate root (with the private file modules it glob re-exports, as
    /// `messages`, `names`, `params`); then each public module, in source order.
    namespaces: Vec<Namespace>,
    /// The `#[repr(C)]` types, all at the crate root, in source order.
    types: Vec<WireType>,
}

struct Namespace {
    /// Module path below the crate root; empty for the root.
    path: Vec<String>,
    doc: Vec<String>,
    consts: Vec<syn::ItemConst>,
}

struct WireType {
    name: String,
    fields: Vec<String>,
    item: syn::Item,
}

fn rust_path(module: &[String], name: &str) -> String {
    module.iter().map(|m| format!("{m}::")).collect::<String>() + name
}

impl Crate {
    fn read(src: &Path) -> Result<Crate> {
        let mut krate = Crate {
            namespaces: vec![Namespace {
                path: vec![],
                doc: vec![],
                consts: vec![],
            }],
            types: vec![],
        };
        krate.read_file(&src.join("lib.rs"), src, &[])?;
        krate.add_fault_codes()?;
        Ok(krate)
    }

    /// The constants of `fault_code`, from [`Fault::ALL`]: the source declares them with a
    /// macro, which syn does not expand.
    fn add_fault_codes(&mut self) -> Result<()> {
        let module = [FAULT_MODULE.to_string()];
        let ns = self
            .namespaces
            .iter_mut()
            .find(|ns| ns.path == module)
            .with_context(|| {
                format!(
                    "protocol/src has no `pub mod {FAULT_MODULE}`: the generator puts the \
                     constants of rtarm_protocol::Fault::ALL there"
                )
            })?;
        if let Some(c) = ns.consts.first() {
            bail!(
                "`{FAULT_MODULE}::{}` is declared as an item: {FAULT_MODULE}'s constants come \
                 from rtarm_protocol::Fault::ALL, declare it in `faults!` in \
                 protocol/src/messages.rs",
                c.ident
            );
        }
        ns.consts = Fault::ALL.iter().map(|&f| fault_constant(f)).collect();
        Ok(())
    }

    /// `submodules`: the directory of the file's `mod x;` files (`src/` for lib.rs,
    /// `src/messages/` for messages.rs).
    fn read_file(&mut self, file: &Path, submodules: &Path, path: &[String]) -> Result<()> {
        let text =
            fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
        let ast = syn::parse_file(&text).with_context(|| format!("parsing {}", file.display()))?;
        self.read_items(&ast.items, file, submodules, path)
    }

    fn read_items(
        &mut self,
        items: &[syn::Item],
        file: &Path,
        submodules: &Path,
        path: &[String],
    ) -> Result<()> {
        let ns = self.namespace_index(path);
        let unsupported = |what: &str| {
            anyhow::anyhow!(
                "{}: {what} in {}: the header generator (xtask/src/c_header.rs) does not know \
                 how to put this into the C header; teach it",
                file.display(),
                if path.is_empty() {
                    "the crate root".to_string()
                } else {
                    path.join("::")
                }
            )
        };
        let glob_reexports: Vec<String> = items.iter().filter_map(glob_reexport).collect();
        let mut files = Vec::new();
        for item in items {
            match item {
                syn::Item::Mod(m) => {
                    if cfg(&m.attrs, file)? == Cfg::Test {
                        continue;
                    }
                    let name = m.ident.to_string();
                    let public = matches!(m.vis, syn::Visibility::Public(_));
                    let flattened = !public && glob_reexports.contains(&name);
                    if !public && !flattened {
                        continue; // not part of the API
                    }
                    let sub_path = if flattened {
                        path.to_vec()
                    } else {
                        let mut p = path.to_vec();
                        p.push(name.clone());
                        let i = self.namespace_index(&p);
                        self.namespaces[i].doc = doc(&m.attrs);
                        p
                    };
                    match &m.content {
                        Some((_, inner)) => {
                            self.read_items(inner, file, &submodules.join(&name), &sub_path)?
                        }
                        None => files.push((name, sub_path)),
                    }
                }
                syn::Item::Const(c) if matches!(c.vis, syn::Visibility::Public(_)) => {
                    if cfg(&c.attrs, file)? == Cfg::Test {
                        continue;
                    }
                    self.namespaces[ns].consts.push(c.clone());
                }
                syn::Item::Struct(s) if is_repr_c(&s.attrs) => {
                    if !path.is_empty() {
                        return Err(unsupported(&format!("#[repr(C)] struct {}", s.ident)));
                    }
                    let fields = match &s.fields {
                        syn::Fields::Named(f) => f
                            .named
                            .iter()
                            .map(|f| f.ident.as_ref().unwrap().to_string())
                            .collect(),
                        _ => {
                            return Err(unsupported(&format!(
                                "#[repr(C)] tuple struct {}",
                                s.ident
                            )))
                        }
                    };
                    self.types.push(WireType {
                        name: s.ident.to_string(),
                        fields,
                        item: item.clone(),
                    });
                }
                syn::Item::Enum(e) if is_repr_c(&e.attrs) => {
                    return Err(unsupported(&format!("#[repr] enum {}", e.ident)))
                }
                syn::Item::Union(u) if is_repr_c(&u.attrs) => {
                    return Err(unsupported(&format!("#[repr] union {}", u.ident)))
                }
                syn::Item::Type(t) if matches!(t.vis, syn::Visibility::Public(_)) => {
                    return Err(unsupported(&format!("type alias {}", t.ident)))
                }
                syn::Item::Static(s) if matches!(s.vis, syn::Visibility::Public(_)) => {
                    return Err(unsupported(&format!("static {}", s.ident)))
                }
                syn::Item::ForeignMod(_) => return Err(unsupported("an extern block")),
                syn::Item::Impl(i)
                    if i.items.iter().any(|i| {
                        matches!(i, syn::ImplItem::Const(c)
                            if matches!(c.vis, syn::Visibility::Public(_)))
                    }) =>
                {
                    return Err(unsupported("an associated constant"))
                }
                syn::Item::Macro(m) if m.mac.path.is_ident("bitflags") => {
                    return Err(unsupported("a bitflags! type"))
                }
                _ => {}
            }
        }
        for (name, sub_path) in files {
            // `mod x;` is `x.rs` or `x/mod.rs` in `submodules`; its own `mod y;` are in `x/`.
            let flat = submodules.join(format!("{name}.rs"));
            let nested = submodules.join(&name).join("mod.rs");
            let Some(found) = [&flat, &nested].into_iter().find(|f| f.exists()) else {
                bail!(
                    "{}: found neither {} nor {}",
                    file.display(),
                    flat.display(),
                    nested.display()
                );
            };
            self.read_file(found, &submodules.join(&name), &sub_path)?;
        }
        Ok(())
    }

    fn namespace_index(&mut self, path: &[String]) -> usize {
        if let Some(i) = self.namespaces.iter().position(|n| n.path == path) {
            return i;
        }
        self.namespaces.push(Namespace {
            path: path.to_vec(),
            doc: vec![],
            consts: vec![],
        });
        self.namespaces.len() - 1
    }
}

/// `pub const NAME: u32 = code;` with the fault's doc, as the `faults!` macro declares it.
fn fault_constant(fault: Fault) -> syn::ItemConst {
    let name = format_ident!("{}", fault.const_name());
    let code = syn::LitInt::new(&fault.code().to_string(), name.span());
    // As `///` lines read: one attribute per line, with the space after the slashes.
    let doc = fault.doc().lines().map(|l| format!(" {l}"));
    syn::parse_quote! {
        #(#[doc = #doc])*
        pub const #name: u32 = #code;
    }
}

#[derive(PartialEq)]
enum Cfg {
    None,
    Test,
}

fn cfg(attrs: &[syn::Attribute], file: &Path) -> Result<Cfg> {
    let mut result = Cfg::None;
    for attr in attrs.iter().filter(|a| a.path().is_ident("cfg")) {
        let is_test = attr.parse_args::<syn::Ident>().is_ok_and(|i| i == "test");
        ensure!(
            is_test,
            "{}: a #[cfg] other than cfg(test) on a public item: the C header has no such \
             condition (teach xtask/src/c_header.rs)",
            file.display()
        );
        result = Cfg::Test;
    }
    Ok(result)
}

/// `pub use name::*;` or `pub use self::name::*;` re-exports module `name` flat.
fn glob_reexport(item: &syn::Item) -> Option<String> {
    let syn::Item::Use(u) = item else { return None };
    if !matches!(u.vis, syn::Visibility::Public(_)) {
        return None;
    }
    let mut tree = &u.tree;
    if let syn::UseTree::Path(p) = tree {
        if p.ident == "self" {
            tree = &p.tree;
        }
    }
    match tree {
        syn::UseTree::Path(p) if matches!(*p.tree, syn::UseTree::Glob(_)) => {
            Some(p.ident.to_string())
        }
        _ => None,
    }
}

fn is_repr_c(attrs: &[syn::Attribute]) -> bool {
    attrs.iter().filter(|a| a.path().is_ident("repr")).any(|a| {
        let mut c = false;
        let _ = a.parse_nested_meta(|m| {
            c |= m.path.is_ident("C") || m.path.is_ident("transparent");
            if m.input.peek(syn::token::Paren) {
                let _args; // align(8), packed(2)
                syn::parenthesized!(_args in m.input);
            }
            Ok(())
        });
        c
    })
}

fn doc(attrs: &[syn::Attribute]) -> Vec<String> {
    attrs
        .iter()
        .filter(|a| a.path().is_ident("doc"))
        .filter_map(|a| match &a.meta {
            syn::Meta::NameValue(syn::MetaNameValue {
                value:
                    syn::Expr::Lit(syn::ExprLit {
                        lit: syn::Lit::Str(s),
                        ..
                    }),
                ..
            }) => Some(s.value()),
            _ => None,
        })
        .flat_map(|s| {
            s.lines()
                .map(|l| l.strip_prefix(' ').unwrap_or(l).to_string())
                .collect::<Vec<_>>()
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Writing the header.
// ---------------------------------------------------------------------------------------------

/// A C comment: `/**` (as cbindgen's `documentation_style = "doxy"`) for an item's
/// documentation, `/*` for a section heading.
fn c_comment(open: &str, lines: &[String]) -> String {
    let mut out = format!("{open}\n");
    for line in lines {
        let line = line.replace("*/", "* /");
        if line.is_empty() {
            out.push_str(" *\n");
        } else {
            writeln!(out, " * {line}").unwrap();
        }
    }
    out.push_str(" */\n");
    out
}

/// `&str` and `[&str; N]` constants, which cbindgen skips.
fn is_string_type(ty: &syn::Type) -> bool {
    match ty {
        syn::Type::Reference(r) => matches!(&*r.elem, syn::Type::Path(p) if p.path.is_ident("str")),
        syn::Type::Array(a) => is_string_type(&a.elem),
        _ => false,
    }
}

fn c_string(s: &str) -> String {
    let mut out = String::from("\"");
    for b in s.bytes() {
        match b {
            b'"' => out.push_str("\\\""),
            b'\\' => out.push_str("\\\\"),
            b' '..=b'~' => out.push(b as char),
            _ => write!(out, "\\{b:03o}").unwrap(),
        }
    }
    out.push('"');
    out
}

/// The generator's own rendering of a string constant: `#define NAME "text"`, or for an
/// array of strings a brace initializer, `#define NAME { "a", "b" }`.
fn string_constant(c: &syn::ItemConst, c_name: &str) -> Result<String> {
    let string = |e: &syn::Expr| match e {
        syn::Expr::Lit(syn::ExprLit {
            lit: syn::Lit::Str(s),
            ..
        }) => Ok(c_string(&s.value())),
        _ => bail!("{c_name}: only string literals are supported in string constants"),
    };
    let mut doc = doc(&c.attrs);
    let value = match &*c.expr {
        syn::Expr::Array(a) => {
            let n = a.elems.len();
            doc.push(format!(
                "(An initializer: `static const char *const names[{n}] = {c_name};`.)"
            ));
            let strings = a.elems.iter().map(string).collect::<Result<Vec<_>>>()?;
            format!("{{ {} }}", strings.join(", "))
        }
        e => string(e)?,
    };
    Ok(format!(
        "{}#define {c_name} {value}\n",
        c_comment("/**", &doc)
    ))
}

/// Runs cbindgen on `source` (Rust items) with `config`.
fn cbindgen(config: Config, source: String, scratch: &Path, name: &str) -> Result<String> {
    let file = scratch.join(format!("{name}.rs"));
    fs::write(&file, source).with_context(|| format!("writing {}", file.display()))?;
    let bindings = Builder::new()
        .with_config(config)
        .with_src(&file)
        .generate()
        .with_context(|| format!("cbindgen on {name}"))?;
    let mut out = Vec::new();
    bindings.write(&mut out);
    String::from_utf8(out).with_context(|| format!("cbindgen on {name} wrote no UTF-8"))
}

fn render(krate: &Crate, config_file: &Path) -> Result<String> {
    let base = Config::from_file(config_file)
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("reading {}", config_file.display()))?;
    let type_prefix = base
        .export
        .prefix
        .clone()
        .context("cbindgen.toml: [export] prefix is unset")?;
    ensure!(
        base.export.renaming_overrides_prefixing,
        "cbindgen.toml: [export] renaming_overrides_prefixing must be true (the constants' names \
         are final)"
    );
    let const_prefix = type_prefix.to_uppercase();
    let scratch = tempfile::tempdir().context("creating a scratch directory for cbindgen")?;

    // The constants, one cbindgen pass per namespace.
    let mut constants = String::new();
    let mut root_renames = Vec::new();
    for (i, ns) in krate.namespaces.iter().enumerate() {
        if ns.consts.is_empty() {
            continue;
        }
        let prefix: String = std::iter::once(const_prefix.clone())
            .chain(ns.path.iter().map(|m| format!("{}_", m.to_uppercase())))
            .collect();
        if ns.path.is_empty() {
            root_renames = ns.consts.iter().map(|c| c.ident.to_string()).collect();
        } else {
            let mut heading = vec![format!("rtarm_protocol::{}", ns.path.join("::"))];
            if !ns.doc.is_empty() {
                heading.push(String::new());
                heading.extend(ns.doc.iter().cloned());
            }
            write!(constants, "\n{}", c_comment("/*", &heading)).unwrap();
        }
        let (strings, plain): (Vec<_>, Vec<_>) = ns
            .consts
            .iter()
            .cloned()
            .partition(|c| is_string_type(&c.ty));
        if !plain.is_empty() {
            let mut config = base.clone();
            config.header = None;
            config.include_guard = None;
            config.pragma_once = false;
            config.autogen_warning = None;
            config.include_version = false;
            config.package_version = false;
            config.no_includes = true;
            config.sys_includes.clear();
            config.includes.clear();
            config.after_includes = None;
            config.trailer = None;
            config.export.prefix = Some(prefix.clone());
            config.export.item_types = vec![ItemType::Constants];
            config.export.rename.clear();
            let text = cbindgen(
                config,
                quote!(#(#plain)*).to_string(),
                scratch.path(),
                &format!("ns{i}"),
            )?;
            write!(constants, "\n{}", text.trim_start_matches('\n')).unwrap();
        }
        for c in &strings {
            let text = string_constant(c, &format!("{prefix}{}", c.ident))?;
            write!(constants, "\n{text}").unwrap();
        }
    }

    // The types, with the banner, include guard and includes; the constants go after the
    // includes. Array lengths name the root constants: give them their C names.
    let banner = base
        .header
        .clone()
        .context("cbindgen.toml: header (the banner) is unset")?;
    ensure!(
        banner.contains("@PROTOCOL_VERSION@"),
        "cbindgen.toml: the banner lacks @PROTOCOL_VERSION@"
    );
    let mut config = base.clone();
    config.header = Some(banner.replace("@PROTOCOL_VERSION@", &PROTOCOL_VERSION.to_string()));
    config.after_includes = Some(constants.trim_end().to_string());
    config.export.item_types = vec![ItemType::Structs];
    config.export.include = krate.types.iter().map(|t| t.name.clone()).collect();
    config.export.rename = root_renames
        .iter()
        .map(|n| (n.clone(), format!("{const_prefix}{n}")))
        .collect();
    let types: Vec<&syn::Item> = krate.types.iter().map(|t| &t.item).collect();
    cbindgen(
        config,
        quote!(#(#types)*).to_string(),
        scratch.path(),
        "types",
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_difference_names_the_line() {
        assert_eq!(first_difference("a\nb\n", "a\nb\n"), None);
        let d = first_difference("a\nb\nc\n", "a\nx\nc\n").unwrap();
        assert_eq!((d.line, d.old.as_str(), d.new.as_str()), (2, "b", "x"));
        let d = first_difference("a\n", "a\nb\n").unwrap();
        assert_eq!(
            (d.line, d.old.as_str(), d.new.as_str()),
            (2, "<end of file>", "b")
        );
        let d = first_difference("a\n", "a").unwrap();
        assert!(d.to_string().contains("final newline"), "{d}");
    }

    #[test]
    fn fault_constants_read_as_declared() {
        let c = fault_constant(Fault::JointGuard);
        assert_eq!(c.ident, "JOINT_GUARD");
        assert_eq!(doc(&c.attrs), vec![Fault::JointGuard.doc().to_string()]);
        assert!(doc(&fault_constant(Fault::None).attrs).is_empty());
    }
}

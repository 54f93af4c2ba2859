//! A Rust file as the tokens the compiler sees, minus what cannot change a result.
//!
//! Comments never reach the token stream; doc comments do (as `#[doc = "..."]` attributes) and
//! are dropped here, everywhere, macro bodies included. Items marked `#[cfg(test)]` or `#[test]`
//! are dropped with their contents. What remains is printed token by token, so whitespace does
//! not count either, and neither do the token edits a formatter makes without changing the
//! program: `use` and `mod` declarations are sorted, and optional punctuation goes (a trailing
//! comma in a list, the comma after a block-bodied match arm or ending a `where` clause, the
//! semicolon after a block's final `return`/`break`/`continue`), and a match arm's or a
//! closure's body is written without braces when it is one expression. A trailing comma inside
//! parentheses stays when it is the only one, unless they follow a name (a call, a signature):
//! `(x,)` is a tuple.

use proc_macro2::{Delimiter, TokenStream, TokenTree};
use quote::ToTokens;
use syn::{Attribute, Item};

/// A parsed source file, reduced to what its compiled code depends on.
pub struct RustSource {
    /// The kept tokens, printed canonically.
    pub canonical: String,
    /// `mod name;` declarations that are kept, with their `#[path]` if any, in order.
    pub modules: Vec<ModuleDecl>,
    /// Paths given to `include_str!` / `include_bytes!` in the kept tokens.
    pub embedded: Vec<String>,
}

/// A `mod name;` whose body lives in another file. Inline modules are flattened into their
/// parent: `nested` carries the names of the inline modules around the declaration.
#[derive(Debug, Clone, PartialEq)]
pub struct ModuleDecl {
    pub nested: Vec<String>,
    pub name: String,
    pub path_attr: Option<String>,
}

pub fn parse(text: &str) -> syn::Result<RustSource> {
    let file = syn::parse_file(text)?;
    let mut file = syn::fold::fold_file(&mut Unbrace, file);
    strip_test_items(&mut file.items);
    let mut modules = Vec::new();
    collect_modules(&file.items, &mut Vec::new(), &mut modules);
    sort_declarations(&mut file.items);
    let tokens = canonical_tokens(file.to_token_stream());
    let mut embedded = Vec::new();
    collect_embedded(&tokens, &mut embedded);
    Ok(RustSource { canonical: tokens.to_string(), modules, embedded })
}

/// `=> { x }` -> `=> x,` and `|a| { x }` -> `|a| x`: a formatter adds and removes these braces.
struct Unbrace;

impl Unbrace {
    /// The expression of `{ expr }` (no statements, label or attributes).
    fn lone_expression(expr: &syn::Expr) -> Option<syn::Expr> {
        let syn::Expr::Block(b) = expr else { return None };
        if b.label.is_some() || !b.attrs.is_empty() {
            return None;
        }
        match b.block.stmts.as_slice() {
            [syn::Stmt::Expr(inner, None)] => Some(inner.clone()),
            [
                syn::Stmt::Expr(jump @ (syn::Expr::Return(_) | syn::Expr::Break(_) | syn::Expr::Continue(_)), Some(_)),
            ] => Some(jump.clone()),
            _ => None,
        }
    }
}

impl syn::fold::Fold for Unbrace {
    fn fold_arm(&mut self, arm: syn::Arm) -> syn::Arm {
        let mut arm = syn::fold::fold_arm(self, arm);
        if let Some(inner) = Self::lone_expression(&arm.body) {
            *arm.body = inner;
            arm.comma = Some(Default::default());
        }
        arm
    }

    fn fold_expr_closure(&mut self, closure: syn::ExprClosure) -> syn::ExprClosure {
        let mut closure = syn::fold::fold_expr_closure(self, closure);
        // With a return type the body must be a block.
        if matches!(closure.output, syn::ReturnType::Default)
            && let Some(inner) = Self::lone_expression(&closure.body)
        {
            *closure.body = inner;
        }
        closure
    }
}

fn is_test_only(attrs: &[Attribute]) -> bool {
    attrs.iter().any(|a| {
        a.path().is_ident("test")
            || (a.path().is_ident("cfg") && a.parse_args::<syn::Ident>().is_ok_and(|id| id == "test"))
    })
}

fn strip_test_items(items: &mut Vec<Item>) {
    items.retain(|item| !is_test_only(item_attrs(item)));
    for item in items {
        match item {
            Item::Mod(m) => {
                if let Some((_, inner)) = &mut m.content {
                    strip_test_items(inner);
                }
            }
            Item::Impl(imp) => imp.items.retain(|i| match i {
                syn::ImplItem::Fn(f) => !is_test_only(&f.attrs),
                syn::ImplItem::Const(c) => !is_test_only(&c.attrs),
                syn::ImplItem::Type(t) => !is_test_only(&t.attrs),
                _ => true,
            }),
            _ => {}
        }
    }
}

/// `use` items first, sorted (with the lists inside them), then `mod name;` declarations,
/// sorted, then everything else in its order: name resolution does not depend on the order
/// of imports, and a formatter reorders both.
fn sort_declarations(items: &mut Vec<Item>) {
    let key = |item: &Item| canonical_tokens(item.to_token_stream()).to_string();
    let (mut uses, rest): (Vec<Item>, Vec<Item>) =
        std::mem::take(items).into_iter().partition(|i| matches!(i, Item::Use(_)));
    for item in &mut uses {
        if let Item::Use(u) = item {
            sort_use_tree(&mut u.tree);
        }
    }
    let (mut mods, mut rest): (Vec<Item>, Vec<Item>) = rest.into_iter().partition(
        |i| matches!(i, Item::Mod(m) if m.content.is_none() && !m.attrs.iter().any(|a| a.path().is_ident("macro_use"))),
    );
    uses.sort_by_cached_key(key);
    mods.sort_by_cached_key(key);
    for item in &mut rest {
        if let Item::Mod(m) = item
            && let Some((_, inner)) = &mut m.content
        {
            sort_declarations(inner);
        }
    }
    items.extend(uses);
    items.extend(mods);
    items.extend(rest);
}

fn sort_use_tree(tree: &mut syn::UseTree) {
    match tree {
        syn::UseTree::Path(p) => sort_use_tree(&mut p.tree),
        syn::UseTree::Group(g) => {
            let mut inner: Vec<syn::UseTree> = std::mem::take(&mut g.items).into_iter().collect();
            inner.iter_mut().for_each(sort_use_tree);
            inner.sort_by_cached_key(|t| t.to_token_stream().to_string());
            if inner.len() == 1 {
                *tree = inner.pop().expect("one element");
            } else {
                g.items = inner.into_iter().collect();
            }
        }
        _ => {}
    }
}

fn item_attrs(item: &Item) -> &[Attribute] {
    match item {
        Item::Const(i) => &i.attrs,
        Item::Enum(i) => &i.attrs,
        Item::ExternCrate(i) => &i.attrs,
        Item::Fn(i) => &i.attrs,
        Item::ForeignMod(i) => &i.attrs,
        Item::Impl(i) => &i.attrs,
        Item::Macro(i) => &i.attrs,
        Item::Mod(i) => &i.attrs,
        Item::Static(i) => &i.attrs,
        Item::Struct(i) => &i.attrs,
        Item::Trait(i) => &i.attrs,
        Item::TraitAlias(i) => &i.attrs,
        Item::Type(i) => &i.attrs,
        Item::Union(i) => &i.attrs,
        Item::Use(i) => &i.attrs,
        _ => &[],
    }
}

fn collect_modules(items: &[Item], nested: &mut Vec<String>, out: &mut Vec<ModuleDecl>) {
    for item in items {
        let Item::Mod(m) = item else { continue };
        match &m.content {
            Some((_, inner)) => {
                nested.push(m.ident.to_string());
                collect_modules(inner, nested, out);
                nested.pop();
            }
            None => out.push(ModuleDecl {
                nested: nested.clone(),
                name: m.ident.to_string(),
                path_attr: m.attrs.iter().find(|a| a.path().is_ident("path")).and_then(|a| match &a.meta {
                    syn::Meta::NameValue(nv) => match &nv.value {
                        syn::Expr::Lit(syn::ExprLit { lit: syn::Lit::Str(s), .. }) => Some(s.value()),
                        _ => None,
                    },
                    _ => None,
                }),
            }),
        }
    }
}

fn is_punct(tree: Option<&TokenTree>, c: char) -> bool {
    matches!(tree, Some(TokenTree::Punct(p)) if p.as_char() == c)
}

fn is_group(tree: Option<&TokenTree>, d: Delimiter) -> bool {
    matches!(tree, Some(TokenTree::Group(g)) if g.delimiter() == d)
}

/// The tokens without doc attributes and without optional punctuation, at every depth.
fn canonical_tokens(tokens: TokenStream) -> TokenStream {
    canonical_group(tokens, Delimiter::None, false)
}

/// Keywords after which parentheses hold an expression or a pattern, not arguments.
const NOT_A_NAME: &[&str] =
    &["return", "break", "in", "match", "if", "while", "let", "for", "yield", "move", "else", "mut", "ref"];

/// Whether parentheses that follow `before` are an argument or parameter list: after a name,
/// a macro's `!`, or the `>` closing generics (not the one of `->` or `=>`).
fn is_call_like(before: &[TokenTree]) -> bool {
    match before {
        [.., TokenTree::Ident(id)] => !NOT_A_NAME.iter().any(|k| id == k),
        [.., prev, TokenTree::Punct(p)] if p.as_char() == '>' => {
            !is_punct(Some(prev), '-') && !is_punct(Some(prev), '=')
        }
        [.., TokenTree::Punct(p)] => p.as_char() == '!',
        _ => false,
    }
}

fn canonical_group(tokens: TokenStream, delimiter: Delimiter, call_like: bool) -> TokenStream {
    let trees: Vec<TokenTree> = tokens.into_iter().collect();
    let mut out: Vec<TokenTree> = Vec::with_capacity(trees.len());
    let mut in_where = false;
    let mut i = 0;
    while i < trees.len() {
        let tree = &trees[i];
        if is_punct(Some(tree), '#') {
            let at = i + 1 + usize::from(is_punct(trees.get(i + 1), '!'));
            if let Some(TokenTree::Group(g)) = trees.get(at)
                && g.delimiter() == Delimiter::Bracket
                && matches!(g.stream().into_iter().next(), Some(TokenTree::Ident(id)) if id == "doc")
            {
                i = at + 1;
                continue;
            }
        }
        if is_punct(Some(tree), ',') {
            let next = trees.get(i + 1);
            let after_arm_block = out.len() >= 2
                && is_group(out.last(), Delimiter::Brace)
                && matches!(&out[out.len() - 2], TokenTree::Punct(p) if p.as_char() == '>');
            let ends_where = in_where && (is_group(next, Delimiter::Brace) || is_punct(next, ';'));
            if after_arm_block || ends_where {
                i += 1;
                continue;
            }
        }
        match tree {
            TokenTree::Ident(id) if id == "where" => in_where = true,
            TokenTree::Punct(p) if p.as_char() == ';' => in_where = false,
            TokenTree::Group(g) if g.delimiter() == Delimiter::Brace => in_where = false,
            _ => {}
        }
        out.push(match tree {
            TokenTree::Group(g) => {
                let call_like = g.delimiter() == Delimiter::Parenthesis && is_call_like(&out);
                let mut kept =
                    proc_macro2::Group::new(g.delimiter(), canonical_group(g.stream(), g.delimiter(), call_like));
                kept.set_span(g.span());
                TokenTree::Group(kept)
            }
            other => other.clone(),
        });
        i += 1;
    }
    drop_trailing_comma(&mut out, delimiter, call_like);
    if delimiter == Delimiter::Brace {
        drop_semicolon_after_final_jump(&mut out);
    }
    out.into_iter().collect()
}

fn drop_trailing_comma(out: &mut Vec<TokenTree>, delimiter: Delimiter, call_like: bool) {
    if delimiter == Delimiter::None || !is_punct(out.last(), ',') {
        return;
    }
    let commas = out.iter().filter(|t| is_punct(Some(t), ',')).count();
    if delimiter != Delimiter::Parenthesis || call_like || commas > 1 {
        out.pop();
    }
}

/// `{ ...; return x; }` -> `{ ...; return x }`.
fn drop_semicolon_after_final_jump(out: &mut Vec<TokenTree>) {
    if !is_punct(out.last(), ';') {
        return;
    }
    let body = &out[..out.len() - 1];
    let start =
        body.iter().rposition(|t| is_punct(Some(t), ';') || is_group(Some(t), Delimiter::Brace)).map_or(0, |p| p + 1);
    if matches!(body.get(start), Some(TokenTree::Ident(id)) if id == "return" || id == "break" || id == "continue") {
        out.pop();
    }
}

/// The string literal of every `include_str!(...)` / `include_bytes!(...)`.
fn collect_embedded(tokens: &TokenStream, out: &mut Vec<String>) {
    let trees: Vec<TokenTree> = tokens.clone().into_iter().collect();
    for (i, tree) in trees.iter().enumerate() {
        match tree {
            TokenTree::Ident(id) if id == "include_str" || id == "include_bytes" => {
                if let (Some(TokenTree::Punct(bang)), Some(TokenTree::Group(args))) =
                    (trees.get(i + 1), trees.get(i + 2))
                    && bang.as_char() == '!'
                    && let Ok(lit) = syn::parse2::<syn::LitStr>(args.stream())
                {
                    out.push(lit.value());
                }
            }
            TokenTree::Group(g) => collect_embedded(&g.stream(), out),
            _ => {}
        }
    }
}

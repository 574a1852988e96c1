//! The real hair shipped in the default database: the six MakeHuman hair-card meshes (CC0, see
//! `core/assets/makehuman/LICENSE-CC0.txt`), placed on the hm08 head as released, imported as strips
//! ([`crate::import::cards`]) and expanded into variations ([`crate::import::variations`]).

use super::{Style, StyleKind};
use crate::error::Result;
use crate::head::Head;
use crate::import::cards::{CardImport, CardOptions, cards_to_strips};
use crate::import::variations::{ImportedStyleSpec, style_from_import};
use crate::obj::ObjMesh;

/// The shipped card meshes: (name, OBJ bytes, tags).
pub const MAKEHUMAN_HAIR: [(&str, &[u8], &[&str]); 6] = [
    (
        "short01",
        include_bytes!("../../assets/makehuman/hair/short01.obj"),
        &["short"],
    ),
    (
        "short02",
        include_bytes!("../../assets/makehuman/hair/short02.obj"),
        &["short"],
    ),
    (
        "short04",
        include_bytes!("../../assets/makehuman/hair/short04.obj"),
        &["short"],
    ),
    (
        "bob01",
        include_bytes!("../../assets/makehuman/hair/bob01.obj"),
        &["medium", "bob"],
    ),
    (
        "bob02",
        include_bytes!("../../assets/makehuman/hair/bob02.obj"),
        &["medium", "bob"],
    ),
    (
        "afro01",
        include_bytes!("../../assets/makehuman/hair/afro01.obj"),
        &["medium", "afro"],
    ),
];

/// Database id of a shipped import.
pub fn style_id(name: &str) -> String {
    format!("scalp-import-{name}")
}

/// Imports the cards of shipped style `index` (its strips and the card walk's figures).
pub fn import_cards(head: &Head, index: usize) -> Result<(CardImport, ObjMesh)> {
    let (name, bytes, _) =
        MAKEHUMAN_HAIR
            .get(index)
            .copied()
            .ok_or_else(|| crate::error::CoreError::Unknown {
                what: "shipped import",
                value: index.to_string(),
            })?;
    let mesh = ObjMesh::parse(bytes)
        .map_err(|e| crate::error::CoreError::Import(format!("shipped {name}.obj: {e}")))?;
    Ok((cards_to_strips(&mesh, head, &CardOptions::default())?, mesh))
}

/// The database style of shipped import `index`.
pub fn generate(head: &Head, index: usize, seed: u64) -> Result<Style> {
    let (name, _, tags) = MAKEHUMAN_HAIR[index.min(MAKEHUMAN_HAIR.len() - 1)];
    let (cards, _) = import_cards(head, index)?;
    let mut all_tags = vec!["imported".to_string(), "makehuman".to_string()];
    all_tags.extend(tags.iter().map(|t| t.to_string()));
    style_from_import(
        &ImportedStyleSpec {
            id: style_id(name),
            name: format!("MakeHuman {name}"),
            kind: StyleKind::Scalp,
            source: format!("import:{name}"),
            tags: all_tags,
            seed,
        },
        &cards.imported,
        head,
    )
}

//! Dense table access: balls and contacts each live in exactly one bevy table.
//!
//! The hot systems take whole columns as slices (`Query::contiguous_iter`) and index them
//! by row, which runs at plain-array speed (see `docs/performance.md`). That needs every
//! ball (and every contact) to share one archetype; a plugin that adds a table component
//! to some balls only would split it, and is stopped here with a message saying how to fix it.

/// Takes the single table chunk of a contiguous query, or `None` when no entity matches.
///
/// # Panics
/// If the query spans several tables: a plugin gave only some entities an extra table
/// component. Give it to all of them, or declare it `#[component(storage = "SparseSet")]`.
pub fn single_chunk<I: Iterator>(mut chunks: I, what: &str) -> Option<I::Item> {
    let first = chunks.next();
    assert!(
        chunks.next().is_none(),
        "{what} are split over several bevy tables: a plugin added a table component to only \
         some of them; add it to all, or use #[component(storage = \"SparseSet\")]"
    );
    first
}

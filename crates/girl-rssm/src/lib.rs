//! `girl-rssm`: see `docs/` and DESIGN for what this crate will hold; it is filled by its own issue.

//! Contact-anchored skills and the skill runner

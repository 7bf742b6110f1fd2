//! Verifiers that judge whether a skill worked

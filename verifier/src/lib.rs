//! Verifiers that judge whether a skill worked.
//!
//! Not built yet: the `Verifier` contract, the ground-truth and noisy verifiers and the retry
//! policy arrive with the agent. Until then skill success in evaluations is judged by the
//! simulator's task semantics (`capstan_sim::pick`). This crate exports nothing.

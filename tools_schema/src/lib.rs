//! Typed tool definitions for capstan planners.
//!
//! Not built yet: the planner's tools (Pick, Open, Close, Drop, MoveBase, Done), their JSON
//! Schemas and call validation arrive with the agent. This crate exists now so that the workspace
//! layout is the final one; it exports nothing.

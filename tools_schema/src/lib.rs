//! Typed tool definitions for capstan planners

//! Episode runner and evaluation harness

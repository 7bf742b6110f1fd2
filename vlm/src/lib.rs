//! Pointing models, including the simulator's oracle pointer

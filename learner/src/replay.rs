//! The chunk replay buffers (issue 5).

"""Small runnable demonstrations of the library's components."""

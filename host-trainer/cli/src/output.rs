//! How a command reports: a table for people, or one JSON document on stdout (`--json`) for
//! scripts. Progress and warnings always go to stderr, so stdout stays parseable.

use serde::Serialize;

/// The global `--json` switch.
#[derive(Clone, Copy, Debug)]
pub struct Output {
    /// Print JSON instead of text.
    pub json: bool,
}

impl Output {
    /// Prints `value` as pretty JSON, or runs `text` to print the human form.
    pub fn emit<T: Serialize>(self, value: &T, text: impl FnOnce()) {
        if self.json {
            match serde_json::to_string_pretty(value) {
                Ok(s) => println!("{s}"),
                Err(e) => eprintln!("error: the report could not be written as JSON: {e}"),
            }
        } else {
            text();
        }
    }
}

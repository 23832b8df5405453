//! Bad input from the user: the one error type the command line turns into exit code 2 and one line.

/// Bad input from the user: the app exits with code 2 and prints this message.
#[derive(Debug)]
pub struct InputError(pub String);
impl std::fmt::Display for InputError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for InputError {}

impl InputError {
    /// `what` about `path`, as one sentence: "<path>: <what>".
    pub fn at(path: &std::path::Path, what: impl std::fmt::Display) -> Self {
        InputError(format!("{}: {what}", path.display()))
    }
}

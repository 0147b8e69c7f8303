//! The error every bad scenario produces: which file, which key, what is allowed.

/// A scenario that cannot be run, with the file and key at fault.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ScenarioError {
    /// The file.
    pub file: String,
    /// Dotted key path (`contact.ball_ball.rsc`), empty for whole-file problems.
    pub key: String,
    /// What is wrong and what is allowed.
    pub message: String,
    /// The override (`--set key=value`, or a sweep's or a study's value) that set the key,
    /// where one did: the value at fault is then on the command line, not in the file.
    pub set_by: Option<String>,
}

impl ScenarioError {
    /// Builds an error.
    pub fn new(file: &str, key: &str, message: impl Into<String>) -> Self {
        Self {
            file: file.to_string(),
            key: key.to_string(),
            message: message.into(),
            set_by: None,
        }
    }

    /// The same error, naming the override that set its key.
    pub fn set_by(self, assignment: Option<&str>) -> Self {
        Self {
            set_by: assignment.map(str::to_string),
            ..self
        }
    }
}

impl std::fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.file)?;
        if let Some(assignment) = &self.set_by {
            write!(f, " with `{assignment}`")?;
        }
        if !self.key.is_empty() {
            write!(f, ": {}", self.key)?;
        }
        write!(f, ": {}", self.message)
    }
}

impl std::error::Error for ScenarioError {}

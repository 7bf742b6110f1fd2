//! The perception model's second question after "where is X": "what do you see?". `look` asks
//! it; the answer is a list of short names of what is in view, read from a JSON array or, as
//! models often answer, from a plain list.

use crate::{Result, VlmError, excerpt};

/// The question asked with the camera image.
pub const DESCRIBE_PROMPT: &str = "List the things you can see in this image that a robot could pick up, open, \
     close or put something on or into: objects by colour and kind (\"red mug\"), furniture (\"table\", \"bin\", \
     \"cabinet\"), doors and drawers. Answer with a JSON array of short lower-case names only, for example \
     [\"red mug\", \"table\"]. Write \" (open)\" after a door or drawer that stands open, as in \
     \"cabinet door (open)\". Answer [] if you see none of them.";

/// What follows the name of a door or drawer seen standing open ("cabinet door (open)").
pub const OPEN_MARK: &str = " (open)";

/// A door's or drawer's name as a description reports it when it stands open.
pub fn mark_open(name: &str) -> String {
    format!("{name}{OPEN_MARK}")
}

/// A reported name without its open mark, and whether it had one.
pub fn split_open_mark(name: &str) -> (&str, bool) {
    match name.trim().strip_suffix(OPEN_MARK.trim_start()) {
        Some(bare) => (bare.trim_end(), true),
        None => (name.trim(), false),
    }
}

/// Most names accepted in one answer: more is an answer about something else.
pub const MAX_NAMES: usize = 40;

/// Reads a description: a JSON array of strings (possibly inside a code fence or a sentence),
/// or else a list of names one per line or separated by commas. Names come back trimmed,
/// lower-case, without bullets or quotes, each once, in the order given.
pub fn parse_description(answer: &str) -> Result<Vec<String>> {
    let unreadable = |why: &str| VlmError::UnreadableAnswer {
        family: "describe",
        why: why.to_string(),
        answer: excerpt(answer, 120),
    };
    let names: Vec<String> = match (answer.find('['), answer.rfind(']')) {
        (Some(a), Some(b)) if a < b => serde_json::from_str::<Vec<serde_json::Value>>(&answer[a..=b])
            .map_err(|e| unreadable(&format!("not a JSON array of names: {e}")))?
            .into_iter()
            .map(|v| v.as_str().map(str::to_string).ok_or_else(|| unreadable("a name that is not a string")))
            .collect::<Result<_>>()?,
        _ => answer.split(['\n', ',', ';']).map(str::to_string).collect(),
    };
    let mut out: Vec<String> = Vec::new();
    for name in names {
        let clean = name
            .trim()
            .trim_start_matches(['-', '*', '•', ' '])
            .trim_start_matches(|c: char| c.is_ascii_digit() || c == '.' || c == ')')
            .trim()
            .trim_matches(['"', '\'', '`', '.'])
            .trim()
            .to_lowercase();
        if clean.is_empty() || out.contains(&clean) {
            continue;
        }
        if clean.chars().count() > 80 {
            return Err(unreadable("a name longer than 80 characters"));
        }
        out.push(clean);
    }
    if out.len() > MAX_NAMES {
        return Err(unreadable(&format!("{} names, at most {MAX_NAMES} are accepted", out.len())));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn descriptions_read_from_json_fences_and_plain_lists() {
        assert_eq!(parse_description("[\"Red mug\", \"table\"]").unwrap(), ["red mug", "table"]);
        let fenced = "Here is what I see:\n```json\n[\"yellow can\", \"bin\", \"yellow can\"]\n```";
        assert_eq!(parse_description(fenced).unwrap(), ["yellow can", "bin"]);
        assert_eq!(parse_description("- red mug\n- blue bowl.\n").unwrap(), ["red mug", "blue bowl"]);
        assert_eq!(parse_description("1. cabinet door, 2. table").unwrap(), ["cabinet door", "table"]);
        assert!(parse_description("[]").unwrap().is_empty());
        assert!(parse_description("nothing").unwrap() == ["nothing"]);
    }

    #[test]
    fn an_open_door_is_read_with_its_mark_and_without_it() {
        let names = parse_description("[\"Cabinet door (open)\", \"drawer\"]").unwrap();
        assert_eq!(names, ["cabinet door (open)", "drawer"]);
        assert_eq!(split_open_mark(&names[0]), ("cabinet door", true));
        assert_eq!(split_open_mark(&names[1]), ("drawer", false));
        assert_eq!(split_open_mark(&mark_open("top drawer")), ("top drawer", true));
    }

    #[test]
    fn garbled_descriptions_are_typed_errors() {
        for bad in ["[\"mug\", 3]", "[not json]"] {
            assert!(matches!(parse_description(bad), Err(VlmError::UnreadableAnswer { .. })), "{bad}");
        }
        let many: Vec<String> = (0..50).map(|i| format!("\"thing {i}\"")).collect();
        assert!(parse_description(&format!("[{}]", many.join(","))).is_err());
        assert!(parse_description(&format!("[\"{}\"]", "x".repeat(100))).is_err());
    }
}

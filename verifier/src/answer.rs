//! Reading a verifier model's yes or no. Models answer "Yes.", "**No**, the mug slipped",
//! `{"answer": "yes"}`, or reason first and conclude with "Final answer: no"; all of these must
//! read the same, and anything else must read as uncertain rather than as a guess.

use serde_json::Value;

use crate::Verdict;

/// The verdict in a model's answer to a yes/no question: the `answer`/`success`/`verdict`
/// field of a JSON answer; else the word after the last "answer:" marker; else the answer's
/// first word; else the only one of yes and no that it contains. Anything else is
/// [`Verdict::Uncertain`].
pub fn parse_yes_no(answer: &str) -> Verdict {
    if let Some(v) = json_verdict(answer) {
        return v;
    }
    let lower = answer.to_lowercase();
    let words = |text: &str| -> Vec<String> {
        text.split(|c: char| !c.is_alphanumeric() && c != '\'').filter(|w| !w.is_empty()).map(str::to_string).collect()
    };
    if let Some(i) = lower.rfind("answer") {
        let after = &lower[i + "answer".len()..];
        if let Some(v) = words(after).first().and_then(|w| word_verdict(w)) {
            return v;
        }
    }
    let all = words(&lower);
    if let Some(v) = all.first().and_then(|w| word_verdict(w)) {
        // "Yes and no", "yes or no": a hedge, not an answer.
        let hedged = matches!(all.get(1).map(String::as_str), Some("and" | "or"))
            && all.get(2).and_then(|w| word_verdict(w)).is_some_and(|other| other != v);
        return if hedged { Verdict::Uncertain } else { v };
    }
    let says_yes = all.iter().any(|w| word_verdict(w) == Some(Verdict::Pass));
    let says_no = all.iter().any(|w| word_verdict(w) == Some(Verdict::Fail));
    match (says_yes, says_no) {
        (true, false) => Verdict::Pass,
        (false, true) => Verdict::Fail,
        _ => Verdict::Uncertain,
    }
}

fn word_verdict(word: &str) -> Option<Verdict> {
    match word {
        "yes" | "true" | "success" | "succeeded" | "pass" => Some(Verdict::Pass),
        "no" | "false" | "failure" | "failed" | "fail" => Some(Verdict::Fail),
        _ => None,
    }
}

/// The verdict of a JSON answer (possibly inside a code fence).
fn json_verdict(answer: &str) -> Option<Verdict> {
    let start = answer.find('{')?;
    let end = answer.rfind('}')?;
    let v: Value = serde_json::from_str(answer.get(start..=end)?).ok()?;
    ["answer", "success", "verdict", "result"].iter().find_map(|k| match &v[*k] {
        Value::Bool(b) => Some(if *b { Verdict::Pass } else { Verdict::Fail }),
        Value::String(s) => word_verdict(s.trim().to_lowercase().as_str()),
        _ => None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_usual_answers_read_the_same() {
        for yes in [
            "Yes",
            "yes.",
            "**Yes**, the mug is in the gripper.",
            "{\"answer\": \"yes\", \"reason\": \"held\"}",
            "```json\n{\"success\": true}\n```",
            "The gripper closed on the mug and lifted it. No slip is visible. Final answer: yes",
            "Answer: YES",
            "The robot succeeded.",
        ] {
            assert_eq!(parse_yes_no(yes), Verdict::Pass, "{yes}");
        }
        for no in [
            "No",
            "no, the drawer is still closed",
            "NO.",
            "{\"verdict\": \"no\"}",
            "{\"success\": false}",
            "It looks like it was picked, but it fell. Answer: no",
            "The door failed to open.",
        ] {
            assert_eq!(parse_yes_no(no), Verdict::Fail, "{no}");
        }
    }

    #[test]
    fn unclear_answers_are_uncertain_not_guessed() {
        for unclear in
            ["", "I cannot tell from these images.", "Yes and no: it was lifted but not held.", "maybe", "{}"]
        {
            assert_eq!(parse_yes_no(unclear), Verdict::Uncertain, "{unclear}");
        }
    }
}

//! From a request's text to clauses: words, sentences, politeness out, idioms rewritten, steps
//! split apart, and each step read as a verb (or none), what it acts on, and its prepositional
//! phrases.

use super::lexicon::{Lexicon, VerbClass};

/// What a prepositional phrase says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Prep {
    /// Where something goes ("in the bin"), or, before the last one, where it is ("on the counter").
    Destination,
    /// Where it comes from ("from the cabinet").
    Source,
    /// What is left out ("except the bowl").
    Except,
    /// What goes with it ("set the table with the mug").
    With,
}

/// How a step without a verb links its subject to a place.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Link {
    /// No link: "the bowl too", "the drawer closed".
    None,
    /// "The beans are in the cabinet": where something is.
    Statement,
    /// "The bowl goes in the bin": where something is to go.
    Belongs,
}

/// One step of a request.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Clause {
    /// The step's words, for messages.
    pub text: String,
    /// What its verb asks for; `None` for a step without one.
    pub verb: Option<VerbClass>,
    /// The verb as written, in its base form where that matters ("set").
    pub verb_word: String,
    /// How a step without a verb links subject and place.
    pub link: Link,
    /// The words of what it acts on, before any preposition ("the mug and the bowl").
    pub object: Vec<String>,
    /// Its prepositional phrases, in order.
    pub phrases: Vec<(Prep, Vec<String>)>,
    /// "closed", "shut": the door or drawer is to end up closed.
    pub closed: bool,
    /// "open": it is to end up open.
    pub opened: bool,
    /// "leave X alone": nothing to do.
    pub alone: bool,
    /// "down": set down where the hand is.
    pub down: bool,
    /// "too", "as well": repeats the step before with a new object.
    pub ellipsis: bool,
}

/// Splits a request into sentences of lower-case words; commas stay as "," words.
pub(super) fn sentences(request: &str) -> Vec<Vec<String>> {
    let chars: Vec<char> = request.to_lowercase().chars().collect();
    let digit = |i: usize| chars.get(i).is_some_and(char::is_ascii_digit);
    let mut out = Vec::new();
    let mut sentence: Vec<String> = Vec::new();
    let mut word = String::new();
    let flush = |word: &mut String, sentence: &mut Vec<String>| {
        if !word.is_empty() {
            split_number_unit(word, sentence);
            word.clear();
        }
    };
    for (i, &c) in chars.iter().enumerate() {
        match c {
            '.' if i > 0 && digit(i - 1) && digit(i + 1) => word.push('.'),
            '.' | '?' | '!' | ';' | ':' => {
                flush(&mut word, &mut sentence);
                if !sentence.is_empty() {
                    out.push(std::mem::take(&mut sentence));
                }
            }
            ',' => {
                flush(&mut word, &mut sentence);
                sentence.push(",".into());
            }
            // Curly apostrophes are apostrophes.
            '\u{2019}' => word.push('\''),
            c if c.is_alphanumeric() || c == '\'' || c == '-' => word.push(c),
            _ => flush(&mut word, &mut sentence),
        }
    }
    flush(&mut word, &mut sentence);
    if !sentence.is_empty() {
        out.push(sentence);
    }
    out
}

/// "20cm" is two words, "20" and "cm".
fn split_number_unit(word: &str, out: &mut Vec<String>) {
    let split = word.find(|c: char| !(c.is_ascii_digit() || c == '.'));
    match split {
        Some(i) if i > 0 && word[..i].parse::<f64>().is_ok() => {
            out.push(word[..i].to_string());
            out.push(word[i..].to_string());
        }
        _ => out.push(word.to_string()),
    }
}

/// Rewrites idioms and drops politeness, the longest phrase first at each word.
pub(super) fn normalise(lex: &Lexicon, words: &[String]) -> Vec<String> {
    let rewrites: Vec<String> = lex.rewrite.keys().cloned().collect();
    let dropped: Vec<String> = lex.politeness.iter().chain(&lex.desire).cloned().collect();
    let mut rewritten = Vec::new();
    let mut i = 0;
    while i < words.len() {
        if let Some(n) = Lexicon::starts_with(&words[i..], &rewrites) {
            let key = words[i..i + n].join(" ");
            rewritten.extend(lex.rewrite[&key].split_whitespace().map(str::to_string));
            i += n;
        } else {
            rewritten.push(words[i].clone());
            i += 1;
        }
    }
    let mut out = Vec::new();
    let mut i = 0;
    while i < rewritten.len() {
        match Lexicon::starts_with(&rewritten[i..], &dropped) {
            Some(n) => i += n,
            None => {
                out.push(rewritten[i].clone());
                i += 1;
            }
        }
    }
    out
}

/// Whether a step starts at these words: a verb, or words that cannot belong to the step
/// before ("and the bowl too", "and the drawer closed", "and the box on the table" after a step
/// that named its own place, "and the bowl from the right cabinet" after one that named where its
/// object comes from).
fn starts_step(lex: &Lexicon, before: &[String], after: &[String]) -> bool {
    let Some(first) = after.iter().find(|w| *w != ",") else { return false };
    if lex.verb_class(first).is_some() && !lex.is(&lex.determiners, first) {
        return true;
    }
    let ends_in_ellipsis = after.last().is_some_and(|w| lex.is(&lex.ellipsis, w));
    let sets_a_state = after.iter().any(|w| lex.is(&lex.closed, w) || lex.is(&lex.opened, w));
    let both = |list: &[String]| [before, after].iter().all(|side| side.iter().any(|w| lex.is(list, w)));
    // "... from the left cabinet and the bowl from the right cabinet": each names its own place.
    ends_in_ellipsis || sets_a_state || both(&lex.destination) || both(&lex.source)
}

/// Splits a sentence into steps: at "then", "afterwards" and the like, and at "and" or a comma
/// where a new step starts.
pub(super) fn steps(lex: &Lexicon, words: &[String]) -> Vec<Vec<String>> {
    let mut segments: Vec<Vec<String>> = vec![Vec::new()];
    for w in words {
        if lex.is(&lex.sequence, w) {
            segments.push(Vec::new());
        } else if let Some(last) = segments.last_mut() {
            last.push(w.clone());
        }
    }
    let mut out = Vec::new();
    for segment in segments {
        let mut start = 0;
        for i in 0..segment.len() {
            let w = segment[i].as_str();
            let breaks = (w == "and" || (w == "," && segment.get(i + 1).is_none_or(|n| n != "and")))
                && i > start
                && starts_step(lex, &segment[start..i], &segment[i + 1..next_break(&segment, i + 1)]);
            if breaks {
                out.push(segment[start..i].to_vec());
                start = i + 1;
            }
        }
        out.push(segment[start..].to_vec());
    }
    out.into_iter()
        .map(|s| {
            let mut s: Vec<String> = s.into_iter().skip_while(|w| w == "," || w == "and").collect();
            while s.last().is_some_and(|w| w == "," || w == "and") {
                s.pop();
            }
            s
        })
        .filter(|s| !s.is_empty())
        .collect()
}

/// The end of the words after a possible break: up to the next "and", or the end.
fn next_break(words: &[String], from: usize) -> usize {
    words[from..].iter().position(|w| w == "and").map_or(words.len(), |p| from + p)
}

/// Reads one step.
pub(super) fn clause(lex: &Lexicon, words: &[String]) -> Clause {
    let text = words.iter().filter(|w| *w != ",").cloned().collect::<Vec<_>>().join(" ");
    let mut verb = None;
    let mut verb_word = String::new();
    let mut link = Link::None;
    let linked: Vec<String>;
    let mut rest: &[String] = words;
    let mut object_words: Vec<String> = Vec::new();
    let negated = Lexicon::starts_with(words, &lex.negation).is_some();
    if let Some(first) = words.first()
        && let Some(class) = lex.verb_class(first)
    {
        verb = Some(class);
        verb_word = first.clone();
        rest = &words[1..];
        // "move forward", "move to the table": driving, not moving a thing.
        if class == VerbClass::Put
            && verb_word.starts_with("mov")
            && rest.first().is_some_and(|n| n == "to" || lex.is(&lex.forward, n) || lex.is(&lex.backward, n))
        {
            verb = Some(VerbClass::Go);
        }
    } else {
        // "The beans are in the cabinet", "everything on the table goes in the bin": the
        // subject's words, then the rest, read as one phrase.
        for (i, _) in words.iter().enumerate().skip(1) {
            let found = Lexicon::starts_with(&words[i..], &lex.belongs)
                .map(|n| (Link::Belongs, n))
                .or_else(|| Lexicon::starts_with(&words[i..], &lex.statement).map(|n| (Link::Statement, n)));
            if let Some((l, n)) = found {
                link = l;
                linked = words[..i].iter().chain(&words[i + n..]).cloned().collect();
                rest = &linked;
                break;
            }
        }
    }
    let mut c = Clause {
        text,
        verb,
        verb_word,
        link,
        object: Vec::new(),
        phrases: Vec::new(),
        closed: false,
        opened: false,
        // A step that says what not to do asks for nothing.
        alone: negated,
        down: false,
        ellipsis: false,
    };
    let mut current: Option<(Prep, Vec<String>)> = None;
    for w in rest {
        let prep = if lex.is(&lex.destination, w) {
            Some(Prep::Destination)
        } else if lex.is(&lex.source, w) {
            Some(Prep::Source)
        } else if lex.is(&lex.except, w) {
            Some(Prep::Except)
        } else if lex.is(&lex.with, w) {
            Some(Prep::With)
        } else {
            None
        };
        if let Some(p) = prep {
            if let Some(done) = current.take() {
                c.phrases.push(done);
            }
            current = Some((p, Vec::new()));
            continue;
        }
        // A door left "open" is a state unless the verb itself opens.
        let state_word = c.verb != Some(VerbClass::Open) && c.verb != Some(VerbClass::Close);
        if lex.is(&lex.closed, w) && (state_word || !object_words.is_empty() || current.is_some()) {
            c.closed = true;
        } else if lex.is(&lex.opened, w) && (state_word || !object_words.is_empty() || current.is_some()) {
            c.opened = true;
        } else if lex.is(&lex.there, w) && current.is_none() && !object_words.is_empty() {
            // "Put the capsule there": the place named before.
            c.phrases.push((Prep::Destination, vec![w.clone()]));
        } else if lex.is(&lex.alone, w) {
            c.alone = true;
        } else if lex.is(&lex.ellipsis, w) {
            c.ellipsis = true;
        } else if w == "down" {
            c.down = true;
        } else if lex.is(&lex.particles, w) && c.verb != Some(VerbClass::Go) {
            // "put it back", "throw it away", "take it out": the verb says it all.
        } else if let Some((_, np)) = current.as_mut() {
            np.push(w.clone());
        } else {
            object_words.push(w.clone());
        }
    }
    if let Some(done) = current.take() {
        c.phrases.push(done);
    }
    c.object = object_words;
    c
}

#[cfg(test)]
mod tests {
    use super::super::lexicon::lexicon;
    use super::*;

    fn steps_of(request: &str) -> Vec<String> {
        let lex = lexicon();
        sentences(request).iter().flat_map(|s| steps(lex, &normalise(lex, s))).map(|s| s.join(" ")).collect()
    }

    #[test]
    fn requests_split_into_steps_where_a_new_step_starts() {
        assert_eq!(
            steps_of("Can you please take the coffee out of the cabinet and set it down on the table?"),
            ["take the coffee from the cabinet", "set it down on the table"]
        );
        assert_eq!(steps_of("put the blue mug, the yellow ball and the brown bowl in the bin").len(), 1);
        assert_eq!(
            steps_of("put the cans into the bin and the box onto the table"),
            ["put the cans into the bin", "the box onto the table"]
        );
        assert_eq!(steps_of("put the teal bottle in the bin and the brown bowl too").len(), 2);
        assert_eq!(
            steps_of("The beans are in the cabinet. Bring them to the table."),
            ["the beans are in the cabinet", "bring them to the table"]
        );
        assert_eq!(steps_of("move forward 0.5m, then turn left"), ["move forward 0.5 m", "turn left"]);
    }

    #[test]
    fn a_step_is_read_as_verb_object_and_phrases() {
        let lex = lexicon();
        let words: Vec<String> = "put the bowl on the counter in the bin".split(' ').map(str::to_string).collect();
        let c = clause(lex, &words);
        assert_eq!(c.verb, Some(VerbClass::Put));
        assert_eq!(c.object, ["the", "bowl"]);
        assert_eq!(c.phrases.len(), 2);
        let words: Vec<String> = "the drawer closed".split(' ').map(str::to_string).collect();
        let c = clause(lex, &words);
        assert!(c.verb.is_none() && c.closed && c.object == ["the", "drawer"]);
    }
}

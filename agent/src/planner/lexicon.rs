//! The planner's words, read from `agent/data/lexicon.toml`: politeness, verbs by what they ask
//! for, prepositions, quantifiers, synonyms and categories.

use std::collections::BTreeMap;
use std::sync::OnceLock;

use serde::Deserialize;

/// The lexicon that ships with the planner.
const LEXICON_TOML: &str = include_str!("../../data/lexicon.toml");

/// What a verb asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Deserialize)]
#[serde(rename_all = "snake_case")]
pub(super) enum VerbClass {
    /// Pick something up (and take it somewhere when a place is named).
    Pick,
    /// Take something somewhere, or to the user.
    Bring,
    /// Put something somewhere (picking it up first when it is not held).
    Put,
    /// Put something in the bin.
    Discard,
    /// Open a door or drawer.
    Open,
    /// Close a door or drawer.
    Close,
    /// Put everything on a surface in the bin.
    Clear,
    /// Drive somewhere.
    Go,
    /// Turn on the spot.
    Turn,
    /// Say what is in view.
    Look,
}

/// The lexicon file.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct Lexicon {
    pub politeness: Vec<String>,
    pub desire: Vec<String>,
    pub statement: Vec<String>,
    pub belongs: Vec<String>,
    pub sequence: Vec<String>,
    pub destination: Vec<String>,
    pub source: Vec<String>,
    pub except: Vec<String>,
    pub with: Vec<String>,
    pub determiners: Vec<String>,
    pub all: Vec<String>,
    pub any: Vec<String>,
    pub pronouns: Vec<String>,
    pub plural_pronouns: Vec<String>,
    pub there: Vec<String>,
    pub generic: Vec<String>,
    pub closed: Vec<String>,
    pub opened: Vec<String>,
    pub alone: Vec<String>,
    pub negation: Vec<String>,
    #[serde(rename = "else")]
    pub others: Vec<String>,
    pub particles: Vec<String>,
    pub whole_room: Vec<String>,
    pub forward: Vec<String>,
    pub backward: Vec<String>,
    pub left: Vec<String>,
    pub right: Vec<String>,
    pub around: Vec<String>,
    pub centimetres: Vec<String>,
    pub degrees: Vec<String>,
    pub collective: Vec<String>,
    pub ellipsis: Vec<String>,
    pub rewrite: BTreeMap<String, String>,
    verbs: BTreeMap<VerbClass, Vec<String>>,
    irregular: BTreeMap<String, String>,
    synonyms: BTreeMap<String, String>,
    categories: BTreeMap<String, Vec<String>>,
    category_words: BTreeMap<String, String>,
}

/// The shipped lexicon, read once. It is part of the program: a broken one is a bug that the
/// tests catch, not an input.
pub(super) fn lexicon() -> &'static Lexicon {
    static LEXICON: OnceLock<Lexicon> = OnceLock::new();
    LEXICON.get_or_init(|| toml::from_str(LEXICON_TOML).expect("agent/data/lexicon.toml is valid"))
}

fn has(list: &[String], word: &str) -> bool {
    list.iter().any(|w| w == word)
}

impl Lexicon {
    /// The class of a verb, in any of its forms ("grabbing", "puts", "placed", "took").
    pub fn verb_class(&self, word: &str) -> Option<VerbClass> {
        let direct = |w: &str| self.verbs.iter().find(|(_, words)| has(words, w)).map(|(c, _)| *c);
        if let Some(base) = self.irregular.get(word) {
            return direct(base);
        }
        if let Some(c) = direct(word) {
            return Some(c);
        }
        for suffix in ["ing", "ed", "es", "s"] {
            let Some(stem) = word.strip_suffix(suffix).filter(|s| s.len() >= 2) else { continue };
            // "grabbing" -> "grab": a doubled last consonant is one letter of the verb.
            let b = stem.as_bytes();
            let undoubled =
                (b.len() > 2 && b[b.len() - 1] == b[b.len() - 2]).then(|| stem[..stem.len() - 1].to_string());
            let candidates = [Some(stem.to_string()), Some(format!("{stem}e")), undoubled];
            if let Some(c) = candidates.iter().flatten().find_map(|w| direct(w)) {
                return Some(c);
            }
        }
        None
    }

    /// Whether `word` is one of `list`'s.
    pub fn is(&self, list: &[String], word: &str) -> bool {
        has(list, word)
    }

    /// The word as names are matched: singular, and the map's word for a synonym.
    pub fn normal(&self, word: &str) -> String {
        let w = word.trim_matches('\'');
        let w = w.strip_suffix("'s").unwrap_or(w);
        if let Some(s) = self.synonyms.get(w) {
            return s.clone();
        }
        let singular = singular(w);
        self.synonyms.get(&singular).cloned().unwrap_or(singular)
    }

    /// Whether a word is a plural form ("mugs", "dishes"): it has a different singular.
    pub fn is_plural(&self, word: &str) -> bool {
        singular(word) != word && !self.is(&self.collective, word)
    }

    /// The category a word names ("drinks" -> drink).
    pub fn category(&self, word: &str) -> Option<&str> {
        self.category_words.get(word).map(String::as_str)
    }

    /// Whether an object of kind `kind` belongs to `category`.
    pub fn in_category(&self, category: &str, kind: &str) -> bool {
        self.categories.get(category).is_some_and(|kinds| has(kinds, kind))
    }

    /// The longest phrase of `phrases` that `words` starts with, as a word count.
    pub fn starts_with(words: &[String], phrases: &[String]) -> Option<usize> {
        phrases
            .iter()
            .filter_map(|p| {
                let p: Vec<&str> = p.split_whitespace().collect();
                (p.len() <= words.len() && p.iter().zip(words).all(|(a, b)| a == b)).then_some(p.len())
            })
            .max()
    }
}

/// A crude singular: "beans" -> "bean", "dishes" -> "dish", "glasses" -> "glass", "fruit" stays.
fn singular(w: &str) -> String {
    if w.len() <= 3 || w.ends_with("ss") || w.ends_with("us") || w.ends_with("is") {
        return w.to_string();
    }
    if let Some(stem) = w.strip_suffix("ies") {
        return format!("{stem}y");
    }
    if let Some(stem) = w.strip_suffix("es")
        && (stem.ends_with("ch") || stem.ends_with("sh") || stem.ends_with('x') || stem.ends_with("ss"))
    {
        return stem.to_string();
    }
    w.strip_suffix('s').unwrap_or(w).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_lexicon_reads_and_knows_verb_forms() {
        let lex = lexicon();
        assert_eq!(lex.verb_class("grabbing"), Some(VerbClass::Pick));
        assert_eq!(lex.verb_class("placing"), Some(VerbClass::Put));
        assert_eq!(lex.verb_class("shut"), Some(VerbClass::Close));
        assert_eq!(lex.verb_class("took"), Some(VerbClass::Pick));
        assert_eq!(lex.verb_class("puts"), Some(VerbClass::Put));
        assert_eq!(lex.verb_class("sing"), None);
        assert_eq!(lex.normal("dishes"), "dish");
        assert_eq!(lex.normal("cups"), "mug");
        assert_eq!(lex.normal("glass"), "glass");
        assert!(lex.is_plural("mugs") && !lex.is_plural("fruit") && !lex.is_plural("glass"));
        assert!(lex.in_category("drink", "bottle") && !lex.in_category("drink", "mug"));
    }
}

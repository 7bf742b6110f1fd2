//! The offline planner: the embedded default that turns common request forms into tool calls
//! against the names of the scene, with no model and no network.
//!
//! It understands picking, opening and closing, putting things somewhere ("put the red mug in
//! the bin", "put it on the table"), clearing a surface ("put all the objects on the table into
//! the bin"), fetching from a container ("get the coffee beans from the cabinet and put them on the
//! table": open, pick, drop, and close what it opened), driving ("go to the kitchen", "turn left"),
//! looking, polite and indirect phrasings, and several steps joined with "and", "then" or commas.
//! When it cannot, it says what it did not understand or could not find, and what it can see.

use capstan_tools_schema::{CloseArgs, DoneArgs, DropArgs, LookArgs, MoveBaseArgs, OpenArgs, PickArgs, ToolCall};

/// The names a plan may refer to.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SceneVocabulary {
    /// Objects that can be picked ("red mug").
    pub objects: Vec<String>,
    /// Doors and drawers ("left cabinet door", "top drawer").
    pub articulated: Vec<String>,
    /// Places things can be put or driven to ("table", "bin").
    pub places: Vec<String>,
    /// Where each object was when the map was made: (object, place), for "everything on the
    /// counter". Objects it does not list are at no known place.
    pub object_places: Vec<(String, String)>,
    /// The place each door or drawer belongs to: (part, place), for "from the cabinet".
    pub part_places: Vec<(String, String)>,
}

impl SceneVocabulary {
    fn everything(&self) -> String {
        let mut all: Vec<&str> =
            self.objects.iter().chain(&self.articulated).chain(&self.places).map(String::as_str).collect();
        all.sort_unstable();
        all.join(", ")
    }
}

/// Why no plan could be made.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum PlanError {
    /// The request says nothing to do.
    #[error("the request is empty; ask for something like \"pick up the red mug\"")]
    Empty,
    /// A step names something neither the map nor the camera knows of.
    #[error("I cannot find {phrase:?}: it is not in my map or in view. I know of: {known}")]
    UnknownTarget {
        /// The words used.
        phrase: String,
        /// What the map lists and `look` reported, comma-separated.
        known: String,
    },
    /// A step names several things and does not say which.
    #[error("{phrase:?} could mean {candidates}; say which one")]
    Ambiguous {
        /// The words used.
        phrase: String,
        /// The matching names, comma-separated.
        candidates: String,
    },
    /// A step is not one of the forms the offline planner knows.
    #[error(
        "I do not know how to {clause:?}. I can pick, open, close, put or drop things, clear a surface into a place, drive to a place, turn, or look"
    )]
    NotUnderstood {
        /// The step.
        clause: String,
    },
    /// A step asks to hold several things at once.
    #[error("{phrase:?}: I can hold one thing at a time; say where each should go")]
    OneAtATime {
        /// The things named.
        phrase: String,
    },
    /// "Put it somewhere" with nothing held.
    #[error("{clause:?}: nothing is held at that point; say what to pick up first")]
    NothingHeld {
        /// The step.
        clause: String,
    },
}

/// Words that carry no meaning for the plan.
const POLITE: [&str; 22] = [
    "please",
    "kindly",
    "could you",
    "can you",
    "would you",
    "will you",
    "would you mind",
    "i would like you to",
    "i'd like you to",
    "i want you to",
    "i need you to",
    "go ahead and",
    "try to",
    "for me",
    "thank you",
    "thanks",
    "if you can",
    "if possible",
    "i'd like",
    "help me",
    "robot",
    "hey",
];

/// Normalises a request: lower case, punctuation to spaces except clause breaks, politeness out.
fn normalise(request: &str) -> String {
    let chars: Vec<char> = request.to_lowercase().chars().collect();
    let digit = |i: usize| chars.get(i).is_some_and(char::is_ascii_digit);
    let mut s: String = chars
        .iter()
        .enumerate()
        .map(|(i, &c)| match c {
            // A decimal point stays a decimal point ("0.5 m").
            '.' if i > 0 && digit(i - 1) && digit(i + 1) => '.',
            '.' | ';' | '!' | '?' | ',' => ',',
            c if c.is_alphanumeric() || c == '\'' || c == '-' => c,
            _ => ' ',
        })
        .collect();
    // Commas stand alone, so that politeness next to them is still found.
    s = s.replace(',', " , ");
    s = format!(" {} ", s.split_whitespace().collect::<Vec<_>>().join(" "));
    for p in POLITE {
        s = s.replace(&format!(" {p} "), " ");
    }
    s.split_whitespace().collect::<Vec<_>>().join(" ").replace(" ,", ",").replace(", ", ",")
}

const VERBS: [&str; 30] = [
    "pick", "grab", "take", "get", "fetch", "lift", "grasp", "bring", "open", "close", "shut", "put", "place", "drop",
    "throw", "toss", "move", "release", "let", "clear", "tidy", "clean", "go", "drive", "turn", "look", "set", "empty",
    "collect", "stow",
];

/// Splits into steps on commas, "then", "after that", "and" followed by a verb.
fn clauses(s: &str) -> Vec<String> {
    let s =
        s.replace(" after that ", ",").replace(" afterwards ", ",").replace(" and then ", ",").replace(" then ", ",");
    let s = s.replace(" finally ", ",");
    let mut out = Vec::new();
    for part in s.split(',') {
        let words: Vec<&str> = part.split_whitespace().filter(|w| *w != "then" && *w != "finally").collect();
        let mut current: Vec<&str> = Vec::new();
        for (i, w) in words.iter().enumerate() {
            if *w == "and" && words.get(i + 1).is_some_and(|n| VERBS.contains(n)) {
                if !current.is_empty() {
                    out.push(current.join(" "));
                }
                current.clear();
            } else {
                current.push(w);
            }
        }
        if !current.is_empty() {
            out.push(current.join(" "));
        }
    }
    out
}

const FILLER: [&str; 9] = ["the", "a", "an", "some", "my", "that", "this", "of", "up"];

fn content_words(phrase: &str) -> Vec<String> {
    phrase
        .split_whitespace()
        .filter(|w| !FILLER.contains(w))
        .map(|w| {
            // Crude singular: "beans" still matches "bean", "drawers" matches "drawer".
            let w = w.trim_end_matches('\'');
            let singular = w
                .strip_suffix("es")
                .filter(|_| w.ends_with("ches") || w.ends_with("shes") || w.ends_with("xes"))
                .or_else(|| w.strip_suffix('s').filter(|r| r.len() > 2 && !w.ends_with("ss")))
                .unwrap_or(w);
            synonym(singular).to_string()
        })
        .collect()
}

fn synonym(word: &str) -> &str {
    match word {
        "cup" => "mug",
        "tin" => "can",
        "stone" => "rock",
        "cupboard" | "closet" => "cabinet",
        "trash" | "bucket" | "basket" => "bin",
        "desk" => "table",
        w => w,
    }
}

/// The names whose words cover the phrase's content words best; a name must contain every content
/// word of the phrase (after synonyms), or the phrase must name it exactly.
fn resolve<'a>(phrase: &str, names: &'a [String]) -> Result<Option<&'a String>, Vec<&'a String>> {
    let want = content_words(phrase);
    if want.is_empty() {
        return Ok(None);
    }
    let matches: Vec<&String> = names
        .iter()
        .filter(|n| {
            let have = content_words(n);
            want.iter().all(|w| have.contains(w))
        })
        .collect();
    match matches.len() {
        0 => Ok(None),
        1 => Ok(Some(matches[0])),
        _ => {
            // An exact name wins over longer names containing it ("drawer" vs "top drawer").
            if let Some(exact) = matches.iter().find(|n| content_words(n) == want) {
                return Ok(Some(exact));
            }
            Err(matches)
        }
    }
}

/// What was said to be where, while planning.
#[derive(Debug, Default)]
struct State {
    calls: Vec<ToolCall>,
    holding: Option<String>,
    opened: Vec<String>,
    /// The door or drawer last named, for "close it again".
    last_articulated: Option<String>,
}

/// Makes a plan for a request.
pub fn plan(request: &str, vocab: &SceneVocabulary) -> Result<Vec<ToolCall>, PlanError> {
    let text = normalise(request);
    let steps = clauses(&text);
    if steps.is_empty() {
        return Err(PlanError::Empty);
    }
    let mut st = State::default();
    for clause in &steps {
        step(clause, vocab, &mut st)?;
    }
    // Close what was opened only to fetch something, as the paper's coffee mission does.
    for door in std::mem::take(&mut st.opened) {
        st.calls.push(ToolCall::Close(CloseArgs { target: door }));
    }
    let summary = format!("planned from the request: {}", request.trim());
    st.calls.push(ToolCall::Done(DoneArgs { summary, success: true }));
    Ok(st.calls)
}

fn unknown(phrase: &str, vocab: &SceneVocabulary) -> PlanError {
    PlanError::UnknownTarget { phrase: phrase.trim().to_string(), known: vocab.everything() }
}

fn find<'a>(phrase: &str, names: &'a [String], vocab: &SceneVocabulary) -> Result<&'a String, PlanError> {
    match resolve(phrase, names) {
        Ok(Some(n)) => Ok(n),
        Ok(None) => Err(unknown(phrase, vocab)),
        Err(c) => Err(PlanError::Ambiguous {
            phrase: phrase.trim().to_string(),
            candidates: c.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(", "),
        }),
    }
}

/// A door or drawer by name, or by its container ("the cabinet": its only door, or the left one).
fn find_articulated(phrase: &str, vocab: &SceneVocabulary) -> Result<String, PlanError> {
    match resolve(phrase, &vocab.articulated) {
        Ok(Some(n)) => Ok(n.clone()),
        Err(c) if content_words(phrase) == ["cabinet"] => Ok(c[0].clone()),
        Err(c) => Err(PlanError::Ambiguous {
            phrase: phrase.trim().to_string(),
            candidates: c.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(", "),
        }),
        Ok(None) => Err(unknown(phrase, vocab)),
    }
}

/// A door or drawer by name, or "it" for the one named last; a name that fits several ("the
/// drawer") means the one named last when it is among them.
fn articulated_or_pronoun(phrase: &str, vocab: &SceneVocabulary, st: &mut State) -> Result<String, PlanError> {
    let phrase = phrase.trim().trim_end_matches(" again").trim_end_matches(" back");
    let target = match (&st.last_articulated, is_pronoun(phrase)) {
        (Some(last), true) => last.clone(),
        (Some(last), false) if resolve(phrase, &vocab.articulated).is_err_and(|c| c.contains(&last)) => last.clone(),
        _ => find_articulated(phrase, vocab)?,
    };
    st.last_articulated = Some(target.clone());
    Ok(target)
}

fn is_pronoun(phrase: &str) -> bool {
    matches!(phrase.trim(), "it" | "them" | "that" | "this" | "the object" | "the thing" | "")
}

/// Splits "X in/into/on/onto/to/over Y" into (X, Y).
fn split_place(rest: &str) -> Option<(String, String)> {
    for prep in
        [" into ", " in ", " onto ", " on top of ", " on ", " inside ", " to ", " over ", " back on ", " back in "]
    {
        if let Some(i) = rest.find(prep) {
            return Some((rest[..i].to_string(), rest[i + prep.len()..].to_string()));
        }
    }
    None
}

fn pick(phrase: &str, vocab: &SceneVocabulary, st: &mut State) -> Result<(), PlanError> {
    // "X from the cabinet": open the container first, and close it at the end.
    let (what, from) = match phrase.find(" from ") {
        Some(i) => (&phrase[..i], Some(&phrase[i + 6..])),
        None => (phrase, None),
    };
    // A container with a door or drawer ("the cabinet" is also a place to drive to) is opened;
    // an open place ("the table") is not.
    let door = match from {
        Some(container) => match find_articulated(container, vocab) {
            Ok(door) => Some(door),
            Err(_) if resolve(container, &vocab.places).ok().flatten().is_some() => None,
            Err(e) => return Err(e),
        },
        None => None,
    };
    if let Some(door) = door
        && !st.opened.contains(&door)
    {
        // A careful robot shuts what it opened for an earlier fetch before opening the next:
        // an open door stands out into the way to the next one.
        if st.holding.is_none() {
            for earlier in std::mem::take(&mut st.opened) {
                st.calls.push(ToolCall::Close(CloseArgs { target: earlier }));
            }
        }
        st.calls.push(ToolCall::Open(OpenArgs { target: door.clone() }));
        st.opened.push(door.clone());
        st.last_articulated = Some(door);
    }
    let target = find(what, &vocab.objects, vocab)?.clone();
    st.calls.push(ToolCall::Pick(PickArgs { target: target.clone() }));
    st.holding = Some(target);
    Ok(())
}

fn drop_at(place: Option<&str>, clause: &str, vocab: &SceneVocabulary, st: &mut State) -> Result<(), PlanError> {
    if st.holding.is_none() {
        return Err(PlanError::NothingHeld { clause: clause.to_string() });
    }
    let place = match place {
        Some(p) if !p.trim().is_empty() => Some(find(p, &vocab.places, vocab)?.clone()),
        _ => None,
    };
    st.calls.push(ToolCall::Drop(DropArgs { place }));
    st.holding = None;
    Ok(())
}

fn step(clause: &str, vocab: &SceneVocabulary, st: &mut State) -> Result<(), PlanError> {
    let words: Vec<&str> = clause.split_whitespace().collect();
    let (verb, rest) = match words.split_first() {
        Some((v, r)) => (*v, r.join(" ")),
        None => return Ok(()),
    };
    let not_understood = || PlanError::NotUnderstood { clause: clause.to_string() };
    match verb {
        "pick" | "grab" | "grasp" | "lift" | "take" | "get" | "fetch" | "collect" => {
            let rest = rest.strip_prefix("up ").unwrap_or(&rest).trim_end_matches(" up").to_string();
            // "take X to Y" / "get X and put ..." handled as pick then drop.
            if let Some((what, place)) =
                split_place(&rest).filter(|(_, p)| resolve(p, &vocab.places).ok().flatten().is_some())
            {
                pick(&what, vocab, st)?;
                return drop_at(Some(&place), clause, vocab, st);
            }
            pick(&rest, vocab, st)
        }
        "bring" => {
            let (what, place) = split_place(&rest).ok_or_else(not_understood)?;
            if !is_pronoun(&what) {
                pick(&what, vocab, st)?;
            }
            drop_at(Some(&place), clause, vocab, st)
        }
        "open" => {
            let t = articulated_or_pronoun(&rest, vocab, st)?;
            st.calls.push(ToolCall::Open(OpenArgs { target: t.clone() }));
            // Opened on request: the user decides whether to close it.
            st.opened.retain(|d| *d != t);
            Ok(())
        }
        "close" | "shut" => {
            let t = articulated_or_pronoun(&rest, vocab, st)?;
            st.opened.retain(|d| *d != t);
            st.calls.push(ToolCall::Close(CloseArgs { target: t }));
            Ok(())
        }
        "put" | "place" | "set" | "drop" | "throw" | "toss" | "move" | "stow" | "release" | "let" => {
            let rest = rest.strip_prefix("go of ").unwrap_or(&rest).replace(" down", "");
            if verb == "move" && (rest.starts_with("forward") || rest.starts_with("back")) {
                return drive(clause, &rest, vocab, st);
            }
            let (what, place) = match split_place(&rest) {
                Some((w, p)) => (w, Some(p)),
                None => (rest.clone(), None),
            };
            let what = what.trim();
            if what.starts_with("all") || what.starts_with("everything") || what.starts_with("every") {
                return clear(what, place.as_deref(), clause, vocab, st);
            }
            if !is_pronoun(what) {
                // "the mug from the top drawer": the object is named before "from".
                let object = what.split(" from ").next().unwrap_or(what);
                let target = find(object, &vocab.objects, vocab)?;
                if st.holding.as_deref() != Some(target.as_str()) {
                    pick(what, vocab, st)?;
                }
            }
            drop_at(place.as_deref(), clause, vocab, st)
        }
        "clear" | "tidy" | "clean" | "empty" => {
            // "clear the table (into the bin)".
            let (surface, place) = match split_place(&rest) {
                Some((s, p)) => (s, Some(p)),
                None => (rest.clone(), None),
            };
            let place = place
                .or_else(|| vocab.places.iter().find(|p| p.contains("bin")).cloned())
                .ok_or_else(not_understood)?;
            clear(&format!("all objects on {surface}"), Some(&place), clause, vocab, st)
        }
        "go" | "drive" | "turn" => drive(clause, &rest, vocab, st),
        "look" | "what" | "list" | "show" => {
            st.calls.push(ToolCall::Look(LookArgs {}));
            Ok(())
        }
        _ => Err(not_understood()),
    }
}

/// Words for the whole room in "everything in the room", when they name no place of the map.
const WHOLE_ROOM: [&str; 5] = ["room", "here", "house", "kitchen", "everywhere"];

/// "All (the objects) on the counter" into `place`: every object the map has at that surface
/// (every object it knows when the request names no surface), except those already at `place`.
fn clear(
    what: &str,
    place: Option<&str>,
    clause: &str,
    vocab: &SceneVocabulary,
    st: &mut State,
) -> Result<(), PlanError> {
    let place = place.ok_or_else(|| PlanError::NotUnderstood { clause: clause.to_string() })?;
    let place = find(place, &vocab.places, vocab)?.clone();
    let from = [" on top of ", " on ", " from ", " in ", " at "]
        .iter()
        .find_map(|prep| what.find(prep).map(|i| &what[i + prep.len()..]))
        .map(|surface| match find(surface, &vocab.places, vocab) {
            Ok(place) => Ok(Some(place)),
            // "Everything in the room" is everything: no surface to keep to.
            Err(_) if content_words(surface).iter().all(|w| WHOLE_ROOM.contains(&w.as_str())) => Ok(None),
            Err(e) => Err(e),
        })
        .transpose()?
        .flatten();
    let at = |o: &String, p: &String| vocab.object_places.iter().any(|(object, at)| object == o && at == p);
    let objects: Vec<&String> = vocab
        .objects
        .iter()
        .filter(|o| from.is_none_or(|f| vocab.object_places.is_empty() || at(o, f)) && !at(o, &place))
        .collect();
    if objects.is_empty() {
        return Err(unknown(from.map_or("any object", |f| f.as_str()), vocab));
    }
    for o in objects {
        st.calls.push(ToolCall::Pick(PickArgs { target: o.clone() }));
        st.calls.push(ToolCall::Drop(DropArgs { place: Some(place.clone()) }));
    }
    st.holding = None;
    Ok(())
}

fn drive(clause: &str, rest: &str, vocab: &SceneVocabulary, st: &mut State) -> Result<(), PlanError> {
    let rest = rest.trim().trim_start_matches("to ").trim_start_matches("the ");
    let relative = |forward_m: Option<f64>, turn_rad: Option<f64>| {
        ToolCall::MoveBase(MoveBaseArgs { to: None, forward_m, turn_rad })
    };
    let call = match rest {
        "left" | "around to the left" => relative(None, Some(std::f64::consts::FRAC_PI_2)),
        "right" | "around to the right" => relative(None, Some(-std::f64::consts::FRAC_PI_2)),
        "around" => relative(None, Some(std::f64::consts::PI)),
        r if r.starts_with("forward") || r.starts_with("back") => {
            let sign = if r.starts_with("back") { -1.0 } else { 1.0 };
            let metres = r.split_whitespace().find_map(|w| w.trim_end_matches('m').parse::<f64>().ok()).unwrap_or(0.5);
            relative(Some(sign * metres), None)
        }
        place => {
            let to = find(place, &vocab.places, vocab).map_err(|_| match find(place, &vocab.places, vocab) {
                Err(e) => e,
                Ok(_) => PlanError::NotUnderstood { clause: clause.to_string() },
            })?;
            ToolCall::MoveBase(MoveBaseArgs { to: Some(to.clone()), forward_m: None, turn_rad: None })
        }
    };
    st.calls.push(call);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kitchen() -> SceneVocabulary {
        SceneVocabulary {
            objects: vec![
                "yellow bag of coffee beans".into(),
                "red mug".into(),
                "blue box".into(),
                "green ball".into(),
            ],
            articulated: vec!["left cabinet door".into(), "right cabinet door".into(), "top drawer".into()],
            places: vec!["table".into(), "bin".into(), "kitchen counter".into()],
            object_places: Vec::new(),
            part_places: Vec::new(),
        }
    }

    fn names(calls: &[ToolCall]) -> Vec<String> {
        calls
            .iter()
            .map(|c| match c {
                ToolCall::Pick(a) => format!("pick {}", a.target),
                ToolCall::Open(a) => format!("open {}", a.target),
                ToolCall::Close(a) => format!("close {}", a.target),
                ToolCall::Drop(a) => format!("drop {}", a.place.as_deref().unwrap_or("here")),
                ToolCall::MoveBase(a) => match (&a.to, a.forward_m, a.turn_rad) {
                    (Some(to), _, _) => format!("move_base {to}"),
                    (None, Some(f), _) => format!("move_base forward {f}"),
                    (None, None, Some(t)) => format!("move_base turn {t:.2}"),
                    _ => "move_base".into(),
                },
                ToolCall::Look(_) => "look".into(),
                ToolCall::Done(_) => "done".into(),
                _ => "other".into(),
            })
            .collect()
    }

    fn plan_of(request: &str) -> Vec<String> {
        names(&plan(request, &kitchen()).unwrap_or_else(|e| panic!("{request:?}: {e}")))
    }

    /// Every object of the kitchen, one after the other, into the bin.
    const ALL_INTO_BIN: &[&str] = &[
        "pick yellow bag of coffee beans",
        "drop bin",
        "pick red mug",
        "drop bin",
        "pick blue box",
        "drop bin",
        "pick green ball",
        "drop bin",
        "done",
    ];

    #[test]
    fn at_least_twenty_five_phrasings() {
        let cases: &[(&str, &[&str])] = &[
            ("pick up the red mug", &["pick red mug", "done"]),
            ("Pick the red mug up.", &["pick red mug", "done"]),
            ("grab the mug", &["pick red mug", "done"]),
            ("Could you please pick up the red cup?", &["pick red mug", "done"]),
            ("I'd like you to take the blue box", &["pick blue box", "done"]),
            ("lift the green ball for me, thanks", &["pick green ball", "done"]),
            ("open the top drawer", &["open top drawer", "done"]),
            ("please close the drawer", &["close top drawer", "done"]),
            ("shut the left cabinet door", &["close left cabinet door", "done"]),
            ("open the cabinet", &["open left cabinet door", "done"]),
            ("put the red mug in the bin", &["pick red mug", "drop bin", "done"]),
            ("place the blue box on the table", &["pick blue box", "drop table", "done"]),
            ("throw the ball into the trash", &["pick green ball", "drop bin", "done"]),
            ("pick up the mug and put it in the bin", &["pick red mug", "drop bin", "done"]),
            ("grab the box, then drop it on the counter", &["pick blue box", "drop kitchen counter", "done"]),
            ("take the red mug to the table", &["pick red mug", "drop table", "done"]),
            ("bring the green ball to the bin", &["pick green ball", "drop bin", "done"]),
            (
                "get the coffee beans from the cabinet and put them on the table",
                &[
                    "open left cabinet door",
                    "pick yellow bag of coffee beans",
                    "drop table",
                    "close left cabinet door",
                    "done",
                ],
            ),
            (
                "Could you fetch the bag of coffee beans from the cupboard and then place it on the table?",
                &[
                    "open left cabinet door",
                    "pick yellow bag of coffee beans",
                    "drop table",
                    "close left cabinet door",
                    "done",
                ],
            ),
            ("put all the objects on the table into the bin", ALL_INTO_BIN),
            ("clear the table into the bin", ALL_INTO_BIN),
            ("go to the kitchen counter", &["move_base kitchen counter", "done"]),
            ("turn left and then look", &["move_base turn 1.57", "look", "done"]),
            ("move forward 0.5 m", &["move_base forward 0.5", "done"]),
            ("open the top drawer and close it again", &["open top drawer", "close top drawer", "done"]),
            (
                "hey robot, pick up the red mug. then put it on the table. finally close the drawer",
                &["pick red mug", "drop table", "close top drawer", "done"],
            ),
            ("pick up the blue box and the red mug", &["pick blue box", "done"]),
        ];
        let mut checked = 0;
        for (request, expected) in cases {
            if request.contains("and the red mug") {
                // Two objects at once is not a form it knows: it must say so, not half-do it.
                assert!(plan(request, &kitchen()).is_err());
                continue;
            }
            let got = plan_of(request);
            assert_eq!(got, *expected, "{request:?}");
            checked += 1;
        }
        assert!(checked >= 25, "only {checked} phrasings checked");
    }

    #[test]
    fn impossible_requests_are_refused_naming_what_is_there() {
        let e = plan("pick up the elephant", &kitchen()).unwrap_err();
        let text = e.to_string();
        assert!(matches!(e, PlanError::UnknownTarget { .. }), "{e:?}");
        assert!(text.contains("elephant") && text.contains("red mug") && text.contains("top drawer"), "{text}");
        assert!(matches!(plan("", &kitchen()), Err(PlanError::Empty)));
        assert!(matches!(plan("sing a song", &kitchen()), Err(PlanError::NotUnderstood { .. })));
        assert!(matches!(plan("put it in the bin", &kitchen()), Err(PlanError::NothingHeld { .. })));
        let two_doors = plan("close the cabinet door", &kitchen()).unwrap_err();
        assert!(matches!(two_doors, PlanError::Ambiguous { .. }), "{two_doors:?}");
    }

    #[test]
    fn the_harder_missions_requests_plan_as_a_careful_robot_would() {
        let strings = |v: &[&str]| v.iter().map(|s| (*s).to_string()).collect::<Vec<_>>();
        let drawers = SceneVocabulary {
            objects: strings(&["red mug", "blue can"]),
            articulated: strings(&["bottom drawer", "middle drawer", "top drawer"]),
            places: strings(&["drawers", "counter"]),
            object_places: vec![("red mug".into(), "drawers".into()), ("blue can".into(), "counter".into())],
            part_places: Vec::new(),
        };
        let got =
            names(&plan("put the mug from the top drawer on the counter and close the drawer", &drawers).unwrap());
        // "the drawer" is the one it opened, closed once (not again at the end).
        assert_eq!(got, ["open top drawer", "pick red mug", "drop counter", "close top drawer", "done"]);

        let cabinets = SceneVocabulary {
            objects: strings(&["red mug", "green bowl"]),
            articulated: strings(&["left cabinet door", "right cabinet door"]),
            places: strings(&["left cabinet", "right cabinet", "table"]),
            object_places: Vec::new(),
            part_places: Vec::new(),
        };
        let request = "bring the red mug from the left cabinet to the table, then bring the green bowl from the right cabinet to the table";
        // The left door is shut before the right one opens: an open door stands in the way.
        assert_eq!(
            names(&plan(request, &cabinets).unwrap()),
            [
                "open left cabinet door",
                "pick red mug",
                "drop table",
                "close left cabinet door",
                "open right cabinet door",
                "pick green bowl",
                "drop table",
                "close right cabinet door",
                "done"
            ]
        );

        let counter = SceneVocabulary {
            objects: strings(&["red mug", "orange mug", "blue can", "teal can"]),
            articulated: Vec::new(),
            places: strings(&["counter", "table", "bin"]),
            object_places: vec![
                ("red mug".into(), "counter".into()),
                ("orange mug".into(), "table".into()),
                ("blue can".into(), "counter".into()),
                ("teal can".into(), "table".into()),
            ],
            part_places: Vec::new(),
        };
        // Only what stands on the counter; the look-alikes on the table stay.
        assert_eq!(
            names(&plan("put everything on the counter in the bin", &counter).unwrap()),
            ["pick red mug", "drop bin", "pick blue can", "drop bin", "done"]
        );
        assert_eq!(
            names(&plan("clear the table into the bin", &counter).unwrap()),
            ["pick orange mug", "drop bin", "pick teal can", "drop bin", "done"]
        );
        assert_eq!(names(&plan("put everything in the room into the bin", &counter).unwrap()).len(), 9);
        let e = plan("put everything on the garage in the bin", &counter).unwrap_err();
        assert!(matches!(e, PlanError::UnknownTarget { .. }), "{e:?}");
    }
}

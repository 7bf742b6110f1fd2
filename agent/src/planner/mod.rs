//! The offline planner: the embedded default that turns requests in plain language into tool
//! calls against the names the robot knows, with no model and no network.
//!
//! It is a small parser, not a list of sentence shapes: [`grammar`] splits a request into
//! sentences and steps and reads each step as a verb, what it acts on and its prepositional
//! phrases, with the words of `agent/data/lexicon.toml` (politeness, verbs by what they ask for,
//! synonyms, categories); this module resolves the noun phrases against the map's inventory,
//! doors, drawers and places and what `look` reported, and turns the steps into calls.
//!
//! What it does as a careful robot would: it opens a door or drawer before taking something
//! from behind it (or putting something into it) unless a `look` reported it open, and closes
//! it again once the object is set down; "X and Y", plurals, categories ("something to drink",
//! "the fruit") and "everything on the counter" become one pick and one drop per object;
//! pronouns and "there" stand for what was named before; a step without a verb ("and the bowl
//! too") repeats the step before. When it cannot, it says which words it did not understand or
//! could not find, and what it knows of.

mod grammar;
mod lexicon;

use capstan_tools_schema::{CloseArgs, DoneArgs, DropArgs, LookArgs, MoveBaseArgs, OpenArgs, PickArgs, ToolCall};

use grammar::{Clause, Link, Prep};
use lexicon::{Lexicon, VerbClass, lexicon};

/// The names a plan may refer to, and what the robot has seen of its doors.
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
    /// The doors and drawers a `look` reported standing open; `None` until a look's answer is
    /// in. Perception tells whether a door is open, not the map.
    pub seen_open: Option<Vec<String>>,
}

impl SceneVocabulary {
    fn everything(&self) -> String {
        let mut all: Vec<&str> =
            self.objects.iter().chain(&self.articulated).chain(&self.places).map(String::as_str).collect();
        all.sort_unstable();
        all.dedup();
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
    /// A step is not one the offline planner understands.
    #[error(
        "I do not know how to {clause:?} (I do not understand {word:?}). I can pick, open, close, put, bring or throw away things, clear a surface, drive to a place, turn, or look"
    )]
    NotUnderstood {
        /// The step.
        clause: String,
        /// The word it could not place.
        word: String,
    },
    /// A step asks to hold several things at once.
    #[error("{phrase:?}: I can hold one thing at a time; say where each should go")]
    OneAtATime {
        /// The things named.
        phrase: String,
    },
    /// "Put it somewhere" with nothing held or named before.
    #[error("{clause:?}: nothing is held or named at that point; say what to pick up first")]
    NothingHeld {
        /// The step.
        clause: String,
    },
}

/// A plan, and whether its first call is a `look` whose answer decides the rest: whether the
/// doors it would open already stand open.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The calls, ending with `done`.
    pub calls: Vec<ToolCall>,
    /// Whether the first call is a `look` the rest depends on; after its answer, plan again with
    /// [`SceneVocabulary::seen_open`] set.
    pub waits_on_look: bool,
}

/// Makes a plan for a request.
pub fn plan(request: &str, vocab: &SceneVocabulary) -> Result<Vec<ToolCall>, PlanError> {
    plan_request(request, vocab).map(|p| p.calls)
}

/// Makes a plan for a request, saying whether it waits on a `look`.
pub fn plan_request(request: &str, vocab: &SceneVocabulary) -> Result<Plan, PlanError> {
    let lex = lexicon();
    let mut reader = Reader::new(vocab, lex);
    let mut any = false;
    for sentence in grammar::sentences(request) {
        let words = grammar::normalise(lex, &sentence);
        for step in grammar::steps(lex, &words) {
            any = true;
            reader.step(&grammar::clause(lex, &step))?;
        }
    }
    if !any {
        return Err(if request.trim().is_empty() {
            PlanError::Empty
        } else {
            PlanError::NotUnderstood { clause: request.trim().to_string(), word: request.trim().to_string() }
        });
    }
    let summary = format!("planned from the request: {}", request.trim());
    if let Some(phrase) = reader.held_together {
        return Err(PlanError::OneAtATime { phrase });
    }
    Ok(compile(&reader.intents, vocab, summary))
}

/// Where a transfer leaves what it picked.
#[derive(Debug, Clone, PartialEq)]
enum Dest {
    /// Held: "fetch the mug".
    Hold,
    /// Where the hand is: "put it down".
    Here,
    /// A place, with the door or drawer to open to put it there.
    Place { place: String, part: Option<String> },
}

/// What a request asks for, before doors are dealt with.
#[derive(Debug, Clone, PartialEq)]
enum Intent {
    /// Pick an object (from behind `source_part`) and leave it at `dest`.
    Transfer {
        object: String,
        source_part: Option<String>,
        dest: Dest,
    },
    Open(String),
    Close(String),
    Drive(MoveBaseArgs),
    Look,
}

/// Where something is said to be: behind a door or drawer, or at a place.
#[derive(Debug, Clone, PartialEq)]
enum Location {
    Part(String),
    Place(String),
}

/// The step before, for a step without a verb ("then the yellow can").
#[derive(Debug, Clone)]
struct Frame {
    verb: VerbClass,
    dest: Dest,
}

/// How many of the things a noun phrase fits it means.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Quantity {
    /// "the mug": exactly one.
    One,
    /// "a drink", "something": any one.
    Any,
    /// "the mugs", "all", "everything", "the fruit": all of them.
    All,
}

/// Reads steps one after another, keeping what was named.
struct Reader<'a> {
    vocab: &'a SceneVocabulary,
    lex: &'a Lexicon,
    intents: Vec<Intent>,
    last_objects: Vec<String>,
    last_part: Option<String>,
    last_place: Option<String>,
    frame: Option<Frame>,
    /// What the user said is where.
    facts: Vec<(String, Location)>,
    /// Several things taken at once with no place named yet: the words that named them.
    held_together: Option<String>,
}

impl<'a> Reader<'a> {
    fn new(vocab: &'a SceneVocabulary, lex: &'a Lexicon) -> Self {
        Self {
            vocab,
            lex,
            intents: Vec::new(),
            last_objects: Vec::new(),
            last_part: None,
            last_place: None,
            frame: None,
            facts: Vec::new(),
            held_together: None,
        }
    }

    fn unknown(&self, phrase: &[String]) -> PlanError {
        PlanError::UnknownTarget { phrase: phrase.join(" "), known: self.vocab.everything() }
    }

    fn not_understood(&self, c: &Clause, word: &str) -> PlanError {
        PlanError::NotUnderstood { clause: c.text.clone(), word: word.to_string() }
    }

    /// The normalised content words of a phrase: no determiners, quantifiers or commas.
    fn content(&self, words: &[String]) -> Vec<String> {
        words
            .iter()
            .filter(|w| *w != "," && *w != "and" && !self.lex.is(&self.lex.determiners, w))
            .filter(|w| !self.lex.is(&self.lex.all, w) && !self.lex.is(&self.lex.any, w))
            .map(|w| self.lex.normal(w))
            .collect()
    }

    fn name_words(&self, name: &str) -> Vec<String> {
        name.split_whitespace().filter(|w| *w != "of").map(|w| self.lex.normal(w)).collect()
    }

    /// The kind of object a name names: the word before "of", else its last word.
    fn kind_of(&self, name: &str) -> String {
        let words: Vec<&str> = name.split_whitespace().collect();
        let head = words.iter().position(|w| *w == "of").and_then(|i| i.checked_sub(1));
        head.or(words.len().checked_sub(1)).and_then(|i| words.get(i)).map_or_else(String::new, |w| self.lex.normal(w))
    }

    /// The names among `names` whose words hold all of `want`.
    fn matching<'n>(&self, want: &[String], names: &'n [String]) -> Vec<&'n String> {
        names.iter().filter(|n| want.iter().all(|w| self.name_words(n).contains(w))).collect()
    }

    fn is_pronoun(&self, words: &[String]) -> bool {
        let content: Vec<&String> = words.iter().filter(|w| *w != ",").collect();
        content.len() == 1
            && (self.lex.is(&self.lex.pronouns, content[0]) || self.lex.is(&self.lex.plural_pronouns, content[0]))
    }

    /// Whether a word means anything to the planner: a word of a name, or of the lexicon's
    /// noun phrases.
    fn knows_word(&self, word: &str) -> bool {
        let l = self.lex;
        let w = l.normal(word);
        let in_names = self.vocab.objects.iter().chain(&self.vocab.articulated).chain(&self.vocab.places);
        in_names.into_iter().any(|n| self.name_words(n).contains(&w))
            || l.category(word).is_some()
            || [&l.determiners, &l.all, &l.any, &l.pronouns, &l.generic, &l.there].iter().any(|list| l.is(list, word))
    }

    /// Where an object is: what the user said, else the map.
    fn location_of(&self, object: &str) -> Option<Location> {
        if let Some((_, at)) = self.facts.iter().rev().find(|(o, _)| o == object) {
            return Some(at.clone());
        }
        self.vocab.object_places.iter().find(|(o, _)| o == object).map(|(_, p)| Location::Place(p.clone()))
    }

    fn place_of_part(&self, part: &str) -> Option<&String> {
        self.vocab.part_places.iter().find(|(p, _)| p == part).map(|(_, place)| place)
    }

    /// Whether an object is at a place, by what was said or the map.
    fn is_at(&self, object: &str, place: &str) -> bool {
        match self.location_of(object) {
            Some(Location::Place(p)) => p == place,
            Some(Location::Part(part)) => self.place_of_part(&part).is_some_and(|p| p == place),
            None => false,
        }
    }

    /// The door or drawer of a place that its name speaks of ("cabinet" -> "cabinet door"), if
    /// exactly one; a place of several drawers has none.
    fn part_of_place(&self, place: &str) -> Option<String> {
        let want = self.name_words(place);
        let at_place: Vec<&String> = if self.vocab.part_places.is_empty() {
            self.vocab.articulated.iter().collect()
        } else {
            self.vocab.part_places.iter().filter(|(_, p)| p == place).map(|(part, _)| part).collect()
        };
        let named: Vec<&&String> =
            at_place.iter().filter(|p| want.iter().all(|w| self.name_words(p).contains(w))).collect();
        (named.len() == 1).then(|| (*named[0]).clone())
    }

    /// The door or drawer behind which an object is, by what was said or the map.
    fn part_holding(&self, object: &str) -> Option<String> {
        match self.location_of(object)? {
            Location::Part(p) => Some(p),
            Location::Place(p) => self.part_of_place(&p),
        }
    }

    /// One place: "the table", "there".
    fn place(&mut self, words: &[String]) -> Result<(String, Option<String>), PlanError> {
        let there = words
            .iter()
            .filter(|w| *w != ",")
            .all(|w| self.lex.is(&self.lex.there, w) || self.lex.is(&self.lex.pronouns, w));
        if there && !words.is_empty() {
            let place = self.last_place.clone().ok_or_else(|| self.unknown(words))?;
            let part = self.part_of_place(&place);
            return Ok((place, part));
        }
        let want = self.content(words);
        let found = self.one_of(&want, words, &self.vocab.places)?;
        if let Some(place) = found {
            self.last_place = Some(place.clone());
            let part = self.part_of_place(&place);
            if let Some(p) = &part {
                self.last_part = Some(p.clone());
            }
            return Ok((place, part));
        }
        // "In the top drawer": the drawer's place, with the drawer to open.
        if let Some(part) = self.one_of(&want, words, &self.vocab.articulated)?
            && let Some(place) = self.place_of_part(&part).cloned()
        {
            self.last_place = Some(place.clone());
            self.last_part = Some(part.clone());
            return Ok((place, Some(part)));
        }
        Err(self.unknown(words))
    }

    /// The one name of `names` that `want` fits: none, one, or an error naming the candidates.
    /// An exact name wins over longer names holding it ("drawer" vs "top drawer").
    fn one_of(&self, want: &[String], words: &[String], names: &[String]) -> Result<Option<String>, PlanError> {
        if want.is_empty() {
            return Ok(None);
        }
        let found = self.matching(want, names);
        match found.len() {
            0 => Ok(None),
            1 => Ok(Some(found[0].clone())),
            _ => {
                if let Some(exact) = found.iter().find(|n| self.name_words(n) == want) {
                    return Ok(Some((*exact).clone()));
                }
                Err(PlanError::Ambiguous {
                    phrase: words.join(" "),
                    candidates: found.iter().map(|s| s.as_str()).collect::<Vec<_>>().join(", "),
                })
            }
        }
    }

    /// Where something comes from: a door or drawer, or a place.
    fn source(&mut self, words: &[String]) -> Result<Location, PlanError> {
        let want = self.content(words);
        let parts = self.matching(&want, &self.vocab.articulated);
        if parts.len() == 1 {
            let part = parts[0].clone();
            self.last_part = Some(part.clone());
            return Ok(Location::Part(part));
        }
        if let Some(place) = self.one_of(&want, words, &self.vocab.places)? {
            if let Some(p) = self.part_of_place(&place) {
                self.last_part = Some(p);
            }
            return Ok(Location::Place(place));
        }
        match self.one_of(&want, words, &self.vocab.articulated)? {
            Some(part) => Ok(Location::Part(part)),
            None => Err(self.unknown(words)),
        }
    }

    /// The doors and drawers a phrase names: "the drawer", "both doors", "it", "the fridge".
    fn parts(&mut self, words: &[String]) -> Result<Vec<String>, PlanError> {
        let mut out = Vec::new();
        for conjunct in conjuncts(words) {
            if self.is_pronoun(&conjunct) {
                let last =
                    self.last_part.clone().or_else(|| self.last_place.as_ref().and_then(|p| self.part_of_place(p)));
                out.push(last.ok_or_else(|| self.unknown(&conjunct))?);
                continue;
            }
            let quantity = self.quantity(&conjunct);
            let mut want = self.content(&conjunct);
            // "The right one": a door, as the one named before.
            if conjunct.len() > 1
                && conjunct.last().is_some_and(|w| w == "one")
                && let Some(kind) = self.last_part.as_ref().and_then(|p| p.split_whitespace().last())
            {
                want.push(self.lex.normal(kind));
            }
            let found: Vec<String> = self.matching(&want, &self.vocab.articulated).into_iter().cloned().collect();
            if quantity == Quantity::All && !found.is_empty() {
                out.extend(found);
                continue;
            }
            let one = match found.len() {
                0 => None,
                1 => Some(found[0].clone()),
                _ => match self.last_part.clone().filter(|l| found.contains(l)) {
                    Some(last) => Some(last),
                    None => self.one_of(&want, &conjunct, &self.vocab.articulated)?,
                },
            };
            let part = match one {
                Some(p) => p,
                // "The fridge": the door of the place.
                None => match self.one_of(&want, &conjunct, &self.vocab.places)? {
                    Some(place) => self.part_of_place(&place).ok_or_else(|| self.unknown(&conjunct))?,
                    None => return Err(self.unknown(&conjunct)),
                },
            };
            out.push(part);
        }
        if let Some(last) = out.last() {
            self.last_part = Some(last.clone());
        }
        Ok(out)
    }

    fn quantity(&self, words: &[String]) -> Quantity {
        let l = self.lex;
        let content: Vec<&String> = words.iter().filter(|w| !l.is(&l.determiners, w) || l.is(&l.any, w)).collect();
        let head = content.iter().rev().find(|w| !l.is(&l.all, w) && !l.is(&l.any, w));
        if words.iter().any(|w| l.is(&l.all, w)) {
            return Quantity::All;
        }
        if head.is_some_and(|h| l.is_plural(h) || l.is(&l.collective, h))
            && words.first().is_none_or(|f| !l.is(&l.any, f))
        {
            return Quantity::All;
        }
        if words.first().is_some_and(|f| l.is(&l.any, f)) {
            return Quantity::Any;
        }
        Quantity::One
    }

    /// The objects a phrase names, in the map's order for sets: "the mug", "the mugs", "it",
    /// "the pink one", "everything on the counter", "something to drink". `at` narrows to what is
    /// at those places; `dest` is left out of sets (what is already there stays).
    fn objects(
        &mut self,
        words: &[String],
        at: &[String],
        except: &[String],
        dest: Option<&str>,
    ) -> Result<Vec<String>, PlanError> {
        let mut out: Vec<String> = Vec::new();
        for conjunct in conjuncts(words) {
            if self.is_pronoun(&conjunct) {
                // "Them", "both": everything taken and still held, when more than one thing is.
                let held: Vec<String> =
                    self.trailing_holds().iter().filter_map(|&i| self.transfer_of(i)).map(str::to_string).collect();
                let plural = conjunct.iter().any(|w| self.lex.is(&self.lex.plural_pronouns, w));
                let named = if plural && held.len() > 1 { held } else { self.last_objects.clone() };
                if named.is_empty() {
                    return Err(self.unknown(&conjunct));
                }
                out.extend(named);
                continue;
            }
            out.extend(self.conjunct_objects(&conjunct, at, except, dest)?);
        }
        if !out.is_empty() {
            self.last_objects.clone_from(&out);
        }
        Ok(out)
    }

    fn conjunct_objects(
        &self,
        conjunct: &[String],
        at: &[String],
        except: &[String],
        dest: Option<&str>,
    ) -> Result<Vec<String>, PlanError> {
        let l = self.lex;
        let quantity = self.quantity(conjunct);
        let mut want = self.content(conjunct);
        // "The pink one": the kind named last.
        if conjunct.len() > 1
            && conjunct.last().is_some_and(|w| w == "one")
            && let Some(kind) = self.last_objects.last().map(|o| self.kind_of(o))
        {
            want.push(kind);
        }
        // "Everything else": not what was named before.
        let mut except = except.to_vec();
        if conjunct.iter().any(|w| l.is(&l.others, w)) {
            except.extend(self.last_objects.iter().cloned());
        }
        let generic = want.iter().any(|w| l.is(&l.generic, w));
        want.retain(|w| !l.is(&l.generic, w));
        let category = conjunct.iter().find_map(|w| l.category(w)).map(str::to_string);
        if let Some(c) = &category {
            want.retain(|w| l.category(w).is_none() && l.normal(c) != *w);
        }
        let everything = want.is_empty() && (generic || quantity == Quantity::All || category.is_some());
        if want.is_empty() && !everything {
            return Err(self.unknown(conjunct));
        }
        let fits = |o: &String| {
            let words = self.name_words(o);
            want.iter().all(|w| words.contains(w))
                && category.as_ref().is_none_or(|c| l.in_category(c, &self.kind_of(o)))
                && !except.contains(o)
        };
        let all: Vec<String> = self.vocab.objects.iter().filter(|o| fits(o)).cloned().collect();
        // A map that lists where nothing is narrows nothing.
        let placed: Vec<String> = if at.is_empty() || (self.vocab.object_places.is_empty() && self.facts.is_empty()) {
            all.clone()
        } else {
            all.iter().filter(|o| at.iter().any(|p| self.is_at(o, p))).cloned().collect()
        };
        let set = quantity == Quantity::All
            || generic
            || (category.is_some() && quantity != Quantity::Any && quantity != Quantity::One)
            || category.as_deref().is_some_and(|c| l.is(&l.collective, c) && quantity != Quantity::Any);
        if set {
            let chosen: Vec<String> = placed.into_iter().filter(|o| dest.is_none_or(|d| !self.is_at(o, d))).collect();
            if chosen.is_empty() {
                return Err(self.unknown(conjunct));
            }
            return Ok(chosen);
        }
        let pool = if placed.is_empty() { all } else { placed };
        match (pool.len(), quantity) {
            (0, _) => Err(self.unknown(conjunct)),
            (1, _) => Ok(pool),
            (_, Quantity::Any) => {
                let free = pool.iter().find(|o| dest.is_none_or(|d| !self.is_at(o, d))).unwrap_or(&pool[0]);
                Ok(vec![free.clone()])
            }
            _ => match pool.iter().find(|o| self.name_words(o) == want) {
                Some(exact) => Ok(vec![exact.clone()]),
                None => Err(PlanError::Ambiguous { phrase: conjunct.join(" "), candidates: pool.join(", ") }),
            },
        }
    }

    /// The place a phrase names, if one, without noting it as named.
    fn clone_place(&self, words: &[String]) -> Option<String> {
        self.one_of(&self.content(words), words, &self.vocab.places).ok().flatten()
    }

    /// The bin, for "throw away".
    fn bin(&mut self) -> Result<(String, Option<String>), PlanError> {
        self.place(&["bin".to_string()])
    }

    /// The places of the phrases before the last destination ("the bowl on the counter in the
    /// bin"); whole rooms ("everything in the room") narrow nothing.
    fn modifiers(&mut self, phrases: &[&Vec<String>]) -> Result<Vec<String>, PlanError> {
        let mut out = Vec::new();
        for words in phrases {
            let content = self.content(words);
            if content.iter().all(|w| self.lex.is(&self.lex.whole_room, w))
                && self.one_of(&content, words, &self.vocab.places).ok().flatten().is_none()
            {
                continue;
            }
            let saved = self.last_place.clone();
            let (place, _) = self.place(words)?;
            self.last_place = saved;
            out.push(place);
        }
        Ok(out)
    }

    fn step(&mut self, c: &Clause) -> Result<(), PlanError> {
        if c.alone {
            // Nothing to do, but "everything else" after it leaves out what it named.
            if let Ok(named) = self.objects(&c.object, &[], &[], None) {
                self.last_objects = named;
            }
            return Ok(());
        }
        match c.verb {
            None => self.verbless(c),
            Some(VerbClass::Open) => self.door(c, true),
            Some(VerbClass::Close) => self.door(c, false),
            Some(VerbClass::Go) => self.drive(c),
            Some(VerbClass::Turn) => self.turn(c),
            Some(VerbClass::Look) => {
                self.intents.push(Intent::Look);
                Ok(())
            }
            Some(VerbClass::Clear) => self.clear(c),
            Some(verb) => self.transfer(c, verb, None),
        }
    }

    fn door(&mut self, c: &Clause, open: bool) -> Result<(), PlanError> {
        let mut words = c.object.clone();
        for (_, np) in &c.phrases {
            words.extend(np.iter().cloned());
        }
        if words.is_empty() {
            return Err(self.not_understood(c, &c.verb_word));
        }
        // "Open the cabinet door and the drawer" names doors; a verb with a state word
        // ("push the drawer closed") says which way.
        let open = if c.closed {
            false
        } else if c.opened {
            true
        } else {
            open
        };
        for part in self.parts(&c.object)? {
            self.intents.push(if open { Intent::Open(part) } else { Intent::Close(part) });
        }
        let verb = if open { VerbClass::Open } else { VerbClass::Close };
        self.frame = Some(Frame { verb, dest: Dest::Hold });
        Ok(())
    }

    /// A step without a verb: where something is, where it belongs, a state, or the step
    /// before again.
    fn verbless(&mut self, c: &Clause) -> Result<(), PlanError> {
        // "Is the drawer open?", "are the cans on the table?": a question about the scene,
        // answered by looking.
        if c.object.first().is_some_and(|w| self.lex.is(&self.lex.statement, w)) {
            self.intents.push(Intent::Look);
            return Ok(());
        }
        let first_content = c.object.iter().find(|w| !self.lex.is(&self.lex.determiners, w));
        if let Some(w) = first_content
            && !self.knows_word(w)
        {
            return Err(self.not_understood(c, w));
        }
        if c.object.is_empty() {
            return match c.phrases.first() {
                Some(_) => Err(self.not_understood(c, &c.text)),
                None => Ok(()),
            };
        }
        match c.link {
            Link::Statement => {
                let objects = self.objects(&c.object, &[], &[], None)?;
                let Some((_, where_)) = c.phrases.iter().find(|(p, _)| *p != Prep::Except) else {
                    return Ok(());
                };
                let location = self.source(where_)?;
                for o in objects {
                    self.facts.push((o, location.clone()));
                }
                Ok(())
            }
            Link::Belongs => self.transfer(c, VerbClass::Put, None),
            Link::None if c.closed || c.opened => {
                for part in self.parts(&c.object)? {
                    self.intents.push(if c.opened { Intent::Open(part) } else { Intent::Close(part) });
                }
                Ok(())
            }
            Link::None => match self.frame.clone() {
                Some(Frame { verb: VerbClass::Open, .. }) => self.door(c, true),
                Some(Frame { verb: VerbClass::Close, .. }) => self.door(c, false),
                Some(frame) => self.transfer(c, frame.verb, Some(frame.dest)),
                None if c.phrases.iter().any(|(p, _)| *p == Prep::Destination) => {
                    self.transfer(c, VerbClass::Put, None)
                }
                None => self.transfer(c, VerbClass::Pick, None),
            },
        }
    }

    /// Pick, bring, put or throw away: one pick and one drop (or hold) per object named.
    fn transfer(&mut self, c: &Clause, verb: VerbClass, repeated: Option<Dest>) -> Result<(), PlanError> {
        let destinations: Vec<&Vec<String>> =
            c.phrases.iter().filter(|(p, _)| *p == Prep::Destination).map(|(_, w)| w).collect();
        let (mut modifier_phrases, mut dest_phrase) = match destinations.split_last() {
            Some((last, rest)) => (rest.to_vec(), Some(*last)),
            None => (Vec::new(), None),
        };
        // "Bring it to me", "bring it here": to the user, so held; "put it here": down.
        let to_the_user = dest_phrase.is_some_and(|w| w.is_empty() || w.iter().all(|w| w == "here"));
        if to_the_user {
            dest_phrase = None;
        }
        // "Throw everything on the table away": what goes in the bin is named by where it is.
        if verb == VerbClass::Discard
            && let Some(words) = dest_phrase
            && self.clone_place(words).is_none_or(|p| !self.name_words(&p).contains(&"bin".to_string()))
        {
            modifier_phrases.push(words);
            dest_phrase = None;
        }
        let mut at = self.modifiers(&modifier_phrases)?;
        let mut source: Option<Location> = None;
        for (_, words) in c.phrases.iter().filter(|(p, _)| *p == Prep::Source) {
            let s = self.source(words)?;
            match &s {
                Location::Place(p) => at.push(p.clone()),
                Location::Part(part) => at.extend(self.place_of_part(part).cloned()),
            }
            source = Some(s);
        }
        let dest = match (dest_phrase, verb) {
            (Some(words), _) => {
                let (place, part) = self.place(words)?;
                Dest::Place { place, part }
            }
            (None, VerbClass::Discard) => {
                let (place, part) = self.bin()?;
                Dest::Place { place, part }
            }
            (None, _) if c.down || (to_the_user && verb == VerbClass::Put) => Dest::Here,
            (None, _) => match &repeated {
                Some(d) => d.clone(),
                None if verb == VerbClass::Put => Dest::Here,
                None => Dest::Hold,
            },
        };
        // "Set the table (with the mug and the bowl)".
        if verb == VerbClass::Put && c.verb_word == "set" && dest_phrase.is_none() && !self.is_pronoun(&c.object) {
            let want = self.content(&c.object);
            if let Some(table) = self.one_of(&want, &c.object, &self.vocab.places)? {
                return self.set_table(c, &table);
            }
        }
        let except: Vec<String> = match c.phrases.iter().find(|(p, _)| *p == Prep::Except) {
            Some((_, words)) => {
                let saved = self.last_objects.clone();
                let out = self.objects(words, &[], &[], None)?;
                self.last_objects = saved;
                out
            }
            None => Vec::new(),
        };
        let dest_place = match &dest {
            Dest::Place { place, .. } => Some(place.clone()),
            _ => None,
        };
        let held = self.held();
        let pronoun = self.is_pronoun(&c.object);
        if c.object.is_empty() || (pronoun && self.last_objects.is_empty()) {
            if c.object.is_empty() && held.is_none() {
                return Err(self.not_understood(c, &c.text));
            }
            if held.is_none() {
                return Err(PlanError::NothingHeld { clause: c.text.clone() });
            }
        }
        let objects = if c.object.is_empty() {
            held.clone().into_iter().collect()
        } else {
            self.objects(&c.object, &at, &except, dest_place.as_deref())?
        };
        // Several things to hold at once wait for a step that says where they go ("get the
        // bowl and the mug and put them on the table"); none that does is refused at the end.
        let taken = self.trailing_holds();
        for object in objects {
            // What was taken in the steps just before is set down, not picked again.
            if let Some(i) = taken.iter().copied().find(|&i| self.transfer_of(i) == Some(object.as_str()))
                && let Some(Intent::Transfer { dest: held_dest, .. }) = self.intents.get_mut(i)
            {
                *held_dest = dest.clone();
                continue;
            }
            let source_part = match &source {
                Some(Location::Part(p)) => Some(p.clone()),
                Some(Location::Place(p)) => self.part_of_place(p),
                None => self.part_holding(&object),
            };
            if let Some(p) = &source_part {
                self.last_part = Some(p.clone());
            }
            self.intents.push(Intent::Transfer { object, source_part, dest: dest.clone() });
        }
        if let Dest::Place { part: Some(p), .. } = &dest {
            self.last_part = Some(p.clone());
        }
        // Several things held at once wait for a step that says where they go ("get the bowl
        // and the mug and put them on the table"); none that does is refused at the end.
        self.held_together = (self.trailing_holds().len() > 1).then(|| c.object.join(" "));
        self.frame = Some(Frame { verb, dest });
        Ok(())
    }

    /// What the hand holds after the steps so far: the object of a transfer that keeps it.
    fn held(&self) -> Option<String> {
        self.trailing_holds().last().and_then(|&i| self.transfer_of(i)).map(str::to_string)
    }

    /// The indices of the transfers at the end of the plan that keep what they pick.
    fn trailing_holds(&self) -> Vec<usize> {
        let n =
            self.intents.iter().rev().take_while(|i| matches!(i, Intent::Transfer { dest: Dest::Hold, .. })).count();
        (self.intents.len() - n..self.intents.len()).collect()
    }

    fn transfer_of(&self, i: usize) -> Option<&str> {
        match self.intents.get(i) {
            Some(Intent::Transfer { object, .. }) => Some(object),
            _ => None,
        }
    }

    /// Each object from where it is (behind its door, if any) to `dest`.
    fn put_all(&mut self, objects: Vec<String>, dest: Dest) {
        for object in objects {
            let source_part = self.part_holding(&object);
            self.intents.push(Intent::Transfer { object, source_part, dest: dest.clone() });
        }
        self.frame = Some(Frame { verb: VerbClass::Put, dest });
    }

    fn set_table(&mut self, c: &Clause, table: &str) -> Result<(), PlanError> {
        let part = self.part_of_place(table);
        let dest = Dest::Place { place: table.to_string(), part };
        let objects = match c.phrases.iter().find(|(p, _)| *p == Prep::With) {
            Some((_, words)) => self.objects(words, &[], &[], Some(table))?,
            None => self.objects(&["the".into(), "tableware".into()], &[], &[], Some(table))?,
        };
        self.put_all(objects, dest);
        Ok(())
    }

    /// "Clear the table (into the bin) (except the box)": everything at the surface.
    fn clear(&mut self, c: &Clause) -> Result<(), PlanError> {
        let dest_words = c.phrases.iter().rev().find(|(p, _)| *p == Prep::Destination).map(|(_, w)| w.clone());
        let (place, part) = match &dest_words {
            Some(w) => self.place(w)?,
            None => self.bin()?,
        };
        let mut surface_words = c.object.clone();
        if surface_words.is_empty()
            && let Some((_, w)) = c.phrases.iter().find(|(p, _)| *p == Prep::Source)
        {
            surface_words.clone_from(w);
        }
        let at = if self.content(&surface_words).is_empty() {
            Vec::new()
        } else {
            let saved = self.last_place.clone();
            let (surface, _) = self.place(&surface_words)?;
            self.last_place = saved;
            vec![surface]
        };
        let except = match c.phrases.iter().find(|(p, _)| *p == Prep::Except) {
            Some((_, words)) => self.objects(words, &[], &[], None)?,
            None => Vec::new(),
        };
        let objects = self.objects(&["everything".into()], &at, &except, Some(&place))?;
        let dest = Dest::Place { place, part };
        self.put_all(objects, dest);
        Ok(())
    }

    fn drive(&mut self, c: &Clause) -> Result<(), PlanError> {
        let l = self.lex;
        let words: Vec<String> =
            c.object.iter().filter(|w| !l.is(&l.particles, w) || l.is(&l.backward, w)).cloned().collect();
        let direction = words.iter().find_map(|w| {
            if l.is(&l.forward, w) {
                Some(1.0)
            } else if l.is(&l.backward, w) {
                Some(-1.0)
            } else {
                None
            }
        });
        if let Some(sign) = direction {
            let metres = distance_m(l, &words).unwrap_or(0.5);
            self.intents.push(Intent::Drive(MoveBaseArgs { to: None, forward_m: Some(sign * metres), turn_rad: None }));
            return Ok(());
        }
        let target = c.phrases.iter().find(|(p, _)| *p == Prep::Destination).map(|(_, w)| w.clone()).unwrap_or(words);
        if target.is_empty() {
            return Err(self.not_understood(c, &c.verb_word));
        }
        let (place, _) = self.place(&target)?;
        self.intents.push(Intent::Drive(MoveBaseArgs { to: Some(place), forward_m: None, turn_rad: None }));
        Ok(())
    }

    fn turn(&mut self, c: &Clause) -> Result<(), PlanError> {
        let l = self.lex;
        let words = &c.object;
        let degrees = words
            .iter()
            .zip(words.iter().skip(1))
            .find_map(|(n, u)| l.is(&l.degrees, u).then(|| n.parse::<f64>().ok()).flatten());
        let sign = if words.iter().any(|w| l.is(&l.right, w)) { -1.0 } else { 1.0 };
        let rad = if words.iter().any(|w| l.is(&l.around, w)) {
            std::f64::consts::PI
        } else if let Some(d) = degrees {
            sign * d.to_radians()
        } else if words.iter().any(|w| l.is(&l.left, w) || l.is(&l.right, w)) {
            sign * std::f64::consts::FRAC_PI_2
        } else {
            return Err(self.not_understood(c, words.first().unwrap_or(&c.verb_word)));
        };
        self.intents.push(Intent::Drive(MoveBaseArgs { to: None, forward_m: None, turn_rad: Some(rad) }));
        Ok(())
    }
}

/// A distance said in metres or centimetres ("0.5 m", "20 cm"), in metres.
fn distance_m(l: &Lexicon, words: &[String]) -> Option<f64> {
    words.iter().enumerate().find_map(|(i, w)| {
        let n = w.parse::<f64>().ok()?;
        let unit = words.get(i + 1);
        Some(if unit.is_some_and(|u| l.is(&l.centimetres, u)) { n / 100.0 } else { n })
    })
}

/// The parts of a phrase joined by "and" or commas.
fn conjuncts(words: &[String]) -> Vec<Vec<String>> {
    words.split(|w| w == "and" || w == ",").filter(|c| !c.is_empty()).map(<[String]>::to_vec).collect()
}

/// The state of a door or drawer while the plan is made.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PartState {
    /// Open; `by_plan` when this plan opened it only to take or put something.
    Open {
        by_plan: bool,
    },
    Closed,
}

/// Turns what was asked into calls, opening what must be opened (unless seen open) and
/// closing again what was opened only for that.
fn compile(intents: &[Intent], vocab: &SceneVocabulary, summary: String) -> Plan {
    let mut calls = Vec::new();
    let mut state: Vec<(String, PartState)> = Vec::new();
    let mut waits_on_look = false;
    let get = |state: &[(String, PartState)], p: &str| state.iter().find(|(n, _)| n == p).map(|(_, s)| *s);
    let set = |state: &mut Vec<(String, PartState)>, p: &str, s: PartState| match state.iter_mut().find(|(n, _)| n == p)
    {
        Some(entry) => entry.1 = s,
        None => state.push((p.to_string(), s)),
    };
    let needs = |intent: Option<&Intent>| -> Vec<String> {
        match intent {
            Some(Intent::Transfer { source_part, dest, .. }) => {
                let dest_part = match dest {
                    Dest::Place { part, .. } => part.clone(),
                    _ => None,
                };
                let mut v: Vec<String> = source_part.iter().cloned().chain(dest_part).collect();
                v.dedup();
                v
            }
            _ => Vec::new(),
        }
    };
    for (i, intent) in intents.iter().enumerate() {
        match intent {
            Intent::Transfer { object, dest, .. } => {
                let parts = needs(Some(intent));
                for p in &parts {
                    if matches!(get(&state, p), Some(PartState::Open { .. })) {
                        continue;
                    }
                    match &vocab.seen_open {
                        Some(seen) if seen.contains(p) => set(&mut state, p, PartState::Open { by_plan: false }),
                        seen => {
                            waits_on_look |= seen.is_none();
                            calls.push(ToolCall::Open(OpenArgs { target: p.clone() }));
                            set(&mut state, p, PartState::Open { by_plan: true });
                        }
                    }
                }
                calls.push(ToolCall::Pick(PickArgs { target: object.clone() }));
                match dest {
                    Dest::Hold => {}
                    Dest::Here => calls.push(ToolCall::Drop(DropArgs { place: None })),
                    Dest::Place { place, .. } => calls.push(ToolCall::Drop(DropArgs { place: Some(place.clone()) })),
                }
                // Shut what was opened only for this, unless the next step needs it too: an
                // open door stands in the way of the next one.
                let next = needs(intents.get(i + 1));
                for p in &parts {
                    if get(&state, p) == Some(PartState::Open { by_plan: true }) && !next.contains(p) {
                        calls.push(ToolCall::Close(CloseArgs { target: p.clone() }));
                        set(&mut state, p, PartState::Closed);
                    }
                }
            }
            Intent::Open(p) => {
                calls.push(ToolCall::Open(OpenArgs { target: p.clone() }));
                set(&mut state, p, PartState::Open { by_plan: false });
            }
            Intent::Close(p) => {
                // Closed already by this plan: asked for once, done once.
                if get(&state, p) != Some(PartState::Closed) {
                    calls.push(ToolCall::Close(CloseArgs { target: p.clone() }));
                    set(&mut state, p, PartState::Closed);
                }
            }
            Intent::Drive(args) => calls.push(ToolCall::MoveBase(args.clone())),
            Intent::Look => calls.push(ToolCall::Look(LookArgs {})),
        }
    }
    for (p, s) in &state {
        if *s == (PartState::Open { by_plan: true }) {
            calls.push(ToolCall::Close(CloseArgs { target: p.clone() }));
        }
    }
    if waits_on_look {
        calls.insert(0, ToolCall::Look(LookArgs {}));
    }
    calls.push(ToolCall::Done(DoneArgs { summary, success: true }));
    Plan { calls, waits_on_look }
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
            seen_open: None,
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

    #[test]
    fn any_string_of_words_is_planned_or_refused_without_panicking() {
        use rand::{Rng, SeedableRng};
        let words = [
            "put",
            "the",
            "it",
            "and",
            ",",
            "then",
            "mug",
            "red",
            "in",
            "on",
            "from",
            "bin",
            "table",
            "all",
            "one",
            "drawer",
            "top",
            "open",
            "close",
            "everything",
            "except",
            "there",
            "too",
            "closed",
            "is",
            "goes",
            "set",
            "a",
            "something",
            "drink",
            "cabinet",
            "door",
            "turn",
            "left",
            "20",
            "cm",
            "forward",
            "back",
            "up",
            ".",
            "don't",
            "else",
            "of",
            "me",
            "with",
            "'",
            "'s",
            "",
        ];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut vocab = kitchen();
        vocab.objects.push(String::new());
        for _ in 0..3000 {
            let n = rng.random_range(0..12);
            let request: Vec<&str> = (0..n).map(|_| words[rng.random_range(0..words.len())]).collect();
            let _ = plan(&request.join(" "), &vocab);
        }
    }

    #[test]
    fn things_taken_together_go_where_the_next_step_says() {
        let k = kitchen();
        let got = names(&plan("get the red mug and the blue box and put them in the bin", &k).unwrap());
        assert_eq!(got, ["pick red mug", "drop bin", "pick blue box", "drop bin", "done"]);
        // With nowhere to go, two things at once are refused, naming them.
        let e = plan("grab the red mug and the blue box, then go to the table", &k).unwrap_err();
        assert!(matches!(&e, PlanError::OneAtATime { phrase } if phrase.contains("blue box")), "{e:?}");
        // "When you're done" is "afterwards".
        let got = names(&plan("put the red mug in the bin and close the top drawer when you're done", &k).unwrap());
        assert_eq!(got, ["pick red mug", "drop bin", "close top drawer", "done"]);
    }

    #[test]
    fn questions_are_looks_and_the_user_is_no_place() {
        let k = kitchen();
        assert_eq!(names(&plan("is the top drawer open?", &k).unwrap()), ["look", "done"]);
        assert_eq!(names(&plan("what's on the table?", &k).unwrap()), ["look", "done"]);
        assert_eq!(names(&plan("bring the red mug to me", &k).unwrap()), ["pick red mug", "done"]);
        assert_eq!(names(&plan("bring the red mug here", &k).unwrap()), ["pick red mug", "done"]);
        assert_eq!(
            names(&plan("pick up the red mug and put it here", &k).unwrap()),
            ["pick red mug", "drop here", "done"]
        );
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
            seen_open: None,
        };
        let got =
            names(&plan("put the mug from the top drawer on the counter and close the drawer", &drawers).unwrap());
        // "the drawer" is the one it opened, closed once (not again at the end).
        // The drawer is opened unless a look first shows it open.
        assert_eq!(got, ["look", "open top drawer", "pick red mug", "drop counter", "close top drawer", "done"]);

        let cabinets = SceneVocabulary {
            objects: strings(&["red mug", "green bowl"]),
            articulated: strings(&["left cabinet door", "right cabinet door"]),
            places: strings(&["left cabinet", "right cabinet", "table"]),
            object_places: Vec::new(),
            part_places: Vec::new(),
            seen_open: None,
        };
        let request = "bring the red mug from the left cabinet to the table, then bring the green bowl from the right cabinet to the table";
        // The left door is shut before the right one opens: an open door stands in the way.
        assert_eq!(
            names(&plan(request, &cabinets).unwrap()),
            [
                "look",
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
            seen_open: None,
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

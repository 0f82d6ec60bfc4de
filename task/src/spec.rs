//! Task specs: what a vision-language model proposes for one failed video — the intended
//! outcome, K reward candidates built from the term library, the Point-of-No-Return window —
//! plus the scene's object placement and the time allowed to complete. Versioned TOML
//! (`format = "tracc-task/1"`); six bundled specs, one per task ([`TaskSpec::bundled`]).
//!
//! ```toml
//! format = "tracc-task/1"
//! task = "kick-target"
//! outcome = "Strike the pad hard with the right foot, then stand still on both feet."
//! ponr_window_s = [2.4, 3.0]
//! completion_s = 3.0
//!
//! [scene]                      # optional: where the object is (motion::align anchor)
//! object_xy_m = [0.52, 0.0]
//!
//! [[candidates]]
//! name = "table-iii"
//! terms = [
//!   { term = "approach", weight = 0.10, body = "either-foot", target = "pad", sigma_m = 0.3 },
//!   { term = "latched", weight = 0.30, event = "strike" },
//!   { term = "contact", weight = 0.22, body = "both-feet", surface = "floor", after = "strike" },
//! ]
//! ```
//!
//! Success criteria are not part of a spec: they are Table IV's, in code ([`crate::success`]).
//! Every error names the file, the line and the field: unknown term names, parameters and
//! keys, weights that are zero, non-finite, larger than 1 in magnitude or of the wrong sign for
//! the term (penalties negative), targets that the task's scene does not have, a window that is
//! empty or lies outside the clip ([`TaskSpec::validate_for_clip`]).

use std::path::Path;

use g1_model::mjcf::{Scene, Task};
use serde::{Deserialize, Serialize};
use toml::Spanned;

use crate::state::Event;
use crate::success;
use crate::terms::{Candidate, Term, TermKind};

/// Format tag (and version) of task specs.
pub const FORMAT: &str = "tracc-task/1";
/// Most reward candidates a spec may carry (the method uses K = 3).
pub const MAX_CANDIDATES: usize = 5;

/// A spec that does not load, with where and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{}{}: {field}: {message}", .source_name, .line.map(|l| format!(":{l}")).unwrap_or_default())]
pub struct SpecError {
    /// The file (or `<reply>`, `<bundled kick-target>`).
    pub source_name: String,
    /// 1-based line, when known.
    pub line: Option<usize>,
    /// The field (`candidates[1].terms[2].weight`, …).
    pub field: String,
    /// What is wrong.
    pub message: String,
}

/// Where the task object stands (see `motion::align`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Placement {
    /// The object's anchor in the floor plane, m (`motion::align::anchor_xy`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object_xy_m: Option<[f64; 2]>,
    /// How the reference is placed: `start` or `event:FRAME:BODY`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub align: Option<String>,
}

/// A loaded, validated task spec.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskSpec {
    /// [`FORMAT`].
    pub format: String,
    /// The task's name (`kick-target`, …).
    pub task: String,
    /// The intended outcome, in words.
    pub outcome: String,
    /// The Point-of-No-Return window [τmin, τmax], s from the reference's start.
    pub ponr_window_s: [f64; 2],
    /// Time allowed after the release to complete the task before its success hold starts to
    /// count against the horizon, s: an episode released at τ lasts τ + completion + the
    /// task's success hold.
    pub completion_s: f64,
    /// Object placement.
    #[serde(default)]
    pub scene: Placement,
    /// The reward candidates.
    pub candidates: Vec<Candidate>,
    /// Where it was loaded from (not part of the spec).
    #[serde(skip)]
    pub source_name: String,
    /// Line of `ponr_window_s` in the source, for errors found later.
    #[serde(skip)]
    window_line: Option<usize>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSpec {
    format: Spanned<String>,
    task: Spanned<String>,
    outcome: Spanned<String>,
    ponr_window_s: Spanned<Vec<f64>>,
    completion_s: Spanned<f64>,
    #[serde(default)]
    scene: Option<Spanned<Placement>>,
    candidates: Spanned<Vec<Spanned<RawCandidate>>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCandidate {
    name: Spanned<String>,
    #[serde(default)]
    note: String,
    #[serde(default)]
    set_to_one_on_success: bool,
    terms: Spanned<Vec<Spanned<RawTerm>>>,
}

#[derive(Deserialize)]
struct RawTerm {
    term: Spanned<String>,
    weight: Spanned<f64>,
    #[serde(default)]
    name: Option<String>,
    #[serde(default)]
    after: Option<Spanned<String>>,
    #[serde(default)]
    until: Option<Spanned<String>>,
    #[serde(flatten)]
    params: toml::Table,
}

struct Source<'a> {
    name: &'a str,
    text: &'a str,
}

impl Source<'_> {
    fn line(&self, offset: usize) -> usize {
        self.text
            .get(..offset.min(self.text.len()))
            .map_or(1, |t| t.matches('\n').count() + 1)
    }

    fn err<T>(
        &self,
        span: Option<std::ops::Range<usize>>,
        field: &str,
        message: String,
    ) -> Result<T, SpecError> {
        Err(SpecError {
            source_name: self.name.to_string(),
            line: span.map(|s| self.line(s.start)),
            field: field.to_string(),
            message,
        })
    }
}

fn event(src: &Source, v: &Spanned<String>, task: Task, field: &str) -> Result<Event, SpecError> {
    let Some(e) = Event::ALL.into_iter().find(|e| e.name() == v.get_ref()) else {
        let names: Vec<&str> = Event::ALL.iter().map(|e| e.name()).collect();
        return src.err(
            Some(v.span()),
            field,
            format!(
                "unknown event `{}` (expected one of {})",
                v.get_ref(),
                names.join(", ")
            ),
        );
    };
    if e.task() != task {
        return src.err(
            Some(v.span()),
            field,
            format!("event `{}` belongs to {}, not {task}", e.name(), e.task()),
        );
    }
    Ok(e)
}

impl TaskSpec {
    /// Parse and validate a spec's text; `source_name` names it in errors.
    pub fn parse(text: &str, source_name: &str) -> Result<TaskSpec, SpecError> {
        let src = Source {
            name: source_name,
            text,
        };
        let raw: RawSpec = match toml::from_str(text) {
            Ok(r) => r,
            Err(e) => {
                let line_text = e
                    .span()
                    .and_then(|s| text.get(..s.start).map(|t| t.matches('\n').count()))
                    .and_then(|k| text.lines().nth(k))
                    .map(|l| l.trim().to_string());
                let field = line_text
                    .as_deref()
                    .and_then(|l| l.split('=').next())
                    .map(|k| k.trim().trim_start_matches('{').trim().to_string())
                    .filter(|k| !k.is_empty())
                    .unwrap_or_else(|| "spec".into());
                return src.err(e.span(), &field, e.message().trim().to_string());
            }
        };
        if raw.format.get_ref() != FORMAT {
            return src.err(
                Some(raw.format.span()),
                "format",
                format!("`{}`: this build reads `{FORMAT}`", raw.format.get_ref()),
            );
        }
        let task: Task = match raw.task.get_ref().parse() {
            Ok(Task::Flat) => {
                return src.err(
                    Some(raw.task.span()),
                    "task",
                    "`flat` has no task to complete".into(),
                );
            }
            Ok(t) => t,
            Err(e) => {
                return src.err(
                    Some(raw.task.span()),
                    "task",
                    format!("`{}`: {e}", raw.task.get_ref()),
                );
            }
        };
        if raw.outcome.get_ref().trim().is_empty() {
            return src.err(Some(raw.outcome.span()), "outcome", "is empty".into());
        }
        let w = raw.ponr_window_s.get_ref();
        let window = match w.as_slice() {
            [a, b] if a.is_finite() && b.is_finite() && *a >= 0.0 && a <= b => [*a, *b],
            [a, b] => {
                return src.err(
                    Some(raw.ponr_window_s.span()),
                    "ponr_window_s",
                    format!("[{a:?}, {b:?}] is not a window 0 ≤ τmin ≤ τmax"),
                );
            }
            _ => {
                return src.err(
                    Some(raw.ponr_window_s.span()),
                    "ponr_window_s",
                    format!("needs two times [τmin, τmax], got {} values", w.len()),
                );
            }
        };
        let completion = *raw.completion_s.get_ref();
        if !(completion.is_finite() && completion > 0.0) {
            return src.err(
                Some(raw.completion_s.span()),
                "completion_s",
                format!("must be a positive time, got {completion}"),
            );
        }
        let scene = raw.scene.map(Spanned::into_inner).unwrap_or_default();
        if let Some(xy) = scene.object_xy_m
            && !xy.iter().all(|x| x.is_finite())
        {
            return src.err(None, "scene.object_xy_m", "must be finite".into());
        }
        let cands = raw.candidates.get_ref();
        if cands.is_empty() || cands.len() > MAX_CANDIDATES {
            return src.err(
                Some(raw.candidates.span()),
                "candidates",
                format!(
                    "needs 1 to {MAX_CANDIDATES} reward candidates (the method uses 3), got {}",
                    cands.len()
                ),
            );
        }
        let mut candidates: Vec<Candidate> = Vec::with_capacity(cands.len());
        for (ci, rc) in cands.iter().enumerate() {
            let rc_span = rc.span();
            let rc = rc.get_ref();
            let cf = format!("candidates[{ci}]");
            let name = rc.name.get_ref().trim().to_string();
            if name.is_empty() {
                return src.err(
                    Some(rc.name.span()),
                    &format!("{cf}.name"),
                    "is empty".into(),
                );
            }
            if candidates.iter().any(|c| c.name == name) {
                return src.err(
                    Some(rc.name.span()),
                    &format!("{cf}.name"),
                    format!("`{name}` names two candidates"),
                );
            }
            let terms_raw = rc.terms.get_ref();
            if terms_raw.is_empty() {
                return src.err(Some(rc_span), &format!("{cf}.terms"), "no terms".into());
            }
            let mut terms: Vec<Term> = Vec::with_capacity(terms_raw.len());
            for (ti, rt) in terms_raw.iter().enumerate() {
                let span = rt.span();
                let rt = rt.get_ref();
                let tf = format!("{cf}.terms[{ti}]");
                let kind_name = rt.term.get_ref();
                if !TermKind::NAMES.contains(&kind_name.as_str()) {
                    return src.err(
                        Some(rt.term.span()),
                        &format!("{tf}.term"),
                        format!(
                            "unknown term `{kind_name}` (the library has: {})",
                            TermKind::NAMES.join(", ")
                        ),
                    );
                }
                let mut table = rt.params.clone();
                table.insert("term".into(), toml::Value::String(kind_name.clone()));
                let kind: TermKind = match toml::Value::Table(table).try_into() {
                    Ok(k) => k,
                    Err(e) => {
                        return src.err(
                            Some(span),
                            &tf,
                            format!("`{kind_name}`: {}", e.message().trim()),
                        );
                    }
                };
                if let Err(m) = kind.check(task) {
                    return src.err(Some(span), &tf, format!("`{kind_name}`: {m}"));
                }
                let weight = *rt.weight.get_ref();
                let wf = format!("{tf}.weight");
                if !(weight.is_finite() && weight != 0.0 && weight.abs() <= 1.0) {
                    return src.err(
                        Some(rt.weight.span()),
                        &wf,
                        format!(
                            "{weight}: weights are finite, non-zero and at most 1 in magnitude"
                        ),
                    );
                }
                if kind.is_penalty() != (weight < 0.0) {
                    return src.err(
                        Some(rt.weight.span()),
                        &wf,
                        if kind.is_penalty() {
                            format!("`{kind_name}` is a penalty: its weight must be negative, got {weight}")
                        } else {
                            format!("`{kind_name}` is a reward: its weight must be positive, got {weight}")
                        },
                    );
                }
                let after = rt
                    .after
                    .as_ref()
                    .map(|v| event(&src, v, task, &format!("{tf}.after")))
                    .transpose()?;
                let until = rt
                    .until
                    .as_ref()
                    .map(|v| event(&src, v, task, &format!("{tf}.until")))
                    .transpose()?;
                let name = rt.name.clone().unwrap_or_else(|| kind_name.clone());
                if terms.iter().any(|t| t.name == name) {
                    return src.err(
                        Some(span),
                        &format!("{tf}.name"),
                        format!(
                            "`{name}` names two terms of `{}`; give each a `name`",
                            rc.name.get_ref()
                        ),
                    );
                }
                terms.push(Term {
                    name,
                    weight,
                    kind,
                    after,
                    until,
                });
            }
            if !terms.iter().any(|t| t.weight > 0.0) {
                return src.err(
                    Some(rc_span),
                    &format!("{cf}.terms"),
                    "no positive term: nothing to learn".into(),
                );
            }
            candidates.push(Candidate {
                name,
                note: rc.note.clone(),
                set_to_one_on_success: rc.set_to_one_on_success,
                terms,
            });
        }
        Ok(TaskSpec {
            format: FORMAT.into(),
            task: task.name().into(),
            outcome: raw.outcome.get_ref().trim().to_string(),
            ponr_window_s: window,
            completion_s: completion,
            scene,
            candidates,
            source_name: source_name.to_string(),
            window_line: Some(src.line(raw.ponr_window_s.span().start)),
        })
    }

    /// Read and validate a spec file.
    pub fn load(path: &Path) -> Result<TaskSpec, SpecError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| SpecError {
            source_name: name.clone(),
            line: None,
            field: "file".into(),
            message: e.to_string(),
        })?;
        Self::parse(&text, &name)
    }

    /// The bundled spec of a task (`None` for `flat`).
    pub fn bundled(task: Task) -> Option<TaskSpec> {
        let text = bundled_text(task)?;
        Self::parse(text, &format!("<bundled {task}>")).ok()
    }

    /// A spec from the command line: a bundled task name (`kick-target`) or a file path.
    pub fn resolve(arg: &str) -> Result<TaskSpec, SpecError> {
        match arg.parse::<Task>() {
            Ok(task) if !Path::new(arg).exists() => Self::bundled(task).ok_or_else(|| SpecError {
                source_name: arg.into(),
                line: None,
                field: "task".into(),
                message: "no bundled spec for this task".into(),
            }),
            _ => Self::load(Path::new(arg)),
        }
    }

    /// The task.
    pub fn task(&self) -> Task {
        self.task.parse().unwrap_or(Task::Flat)
    }

    /// The task's scene with the object placed as the spec says.
    pub fn scene(&self) -> Scene {
        let scene = Scene::default_for(self.task());
        match self.scene.object_xy_m {
            Some(xy) => motion::align::with_anchor_xy(&scene, xy),
            None => scene,
        }
    }

    /// Episode time after the release: completion + the task's success hold, s.
    pub fn after_release_s(&self) -> f64 {
        self.completion_s + success::hold_s(self.task())
    }

    /// A candidate by name, or by index (`0`, `1`, …).
    pub fn candidate(&self, key: &str) -> Option<&Candidate> {
        self.candidates.iter().find(|c| c.name == key).or_else(|| {
            key.parse::<usize>()
                .ok()
                .and_then(|i| self.candidates.get(i))
        })
    }

    /// Check the window against a reference clip of `duration_s`: τmax must not pass the
    /// clip's end (after it there is nothing left to track or release).
    pub fn validate_for_clip(&self, duration_s: f64) -> Result<(), SpecError> {
        let [a, b] = self.ponr_window_s;
        if b > duration_s + 1e-9 {
            return Err(SpecError {
                source_name: self.source_name.clone(),
                line: self.window_line,
                field: "ponr_window_s".into(),
                message: format!(
                    "[{a:?}, {b:?}] s lies outside the clip (the reference lasts {duration_s:.3} s)"
                ),
            });
        }
        Ok(())
    }

    /// The spec as TOML text that [`TaskSpec::parse`] reads back to an equal spec.
    pub fn to_toml(&self) -> String {
        use std::fmt::Write as _;
        let q = |s: &str| toml::Value::String(s.to_string()).to_string();
        let mut out = String::new();
        let _ = writeln!(out, "# tracc task spec");
        let _ = writeln!(out, "format = {}", q(&self.format));
        let _ = writeln!(out, "task = {}", q(&self.task));
        let _ = writeln!(out, "outcome = {}", q(&self.outcome));
        let _ = writeln!(
            out,
            "ponr_window_s = [{:?}, {:?}]",
            self.ponr_window_s[0], self.ponr_window_s[1]
        );
        let _ = writeln!(out, "completion_s = {:?}", self.completion_s);
        if self.scene != Placement::default() {
            let _ = writeln!(out, "\n[scene]");
            if let Some([x, y]) = self.scene.object_xy_m {
                let _ = writeln!(out, "object_xy_m = [{x:?}, {y:?}]");
            }
            if let Some(a) = &self.scene.align {
                let _ = writeln!(out, "align = {}", q(a));
            }
        }
        for c in &self.candidates {
            let _ = writeln!(out, "\n[[candidates]]");
            let _ = writeln!(out, "name = {}", q(&c.name));
            if !c.note.is_empty() {
                let _ = writeln!(out, "note = {}", q(&c.note));
            }
            if c.set_to_one_on_success {
                let _ = writeln!(out, "set_to_one_on_success = true");
            }
            let _ = writeln!(out, "terms = [");
            for t in &c.terms {
                let mut fields = vec![format!("term = {}", q(t.kind.name()))];
                if t.name != t.kind.name() {
                    fields.push(format!("name = {}", q(&t.name)));
                }
                fields.push(format!("weight = {:?}", t.weight));
                if let Ok(toml::Value::Table(params)) = toml::Value::try_from(t.kind) {
                    for (k, v) in params {
                        if k != "term" {
                            fields.push(format!("{k} = {v}"));
                        }
                    }
                }
                if let Some(e) = t.after {
                    fields.push(format!("after = {}", q(e.name())));
                }
                if let Some(e) = t.until {
                    fields.push(format!("until = {}", q(e.name())));
                }
                let _ = writeln!(out, "  {{ {} }},", fields.join(", "));
            }
            let _ = writeln!(out, "]");
        }
        out
    }
}

/// The text of a bundled spec.
pub fn bundled_text(task: Task) -> Option<&'static str> {
    Some(match task {
        Task::Flat => return None,
        Task::KickTarget => include_str!("../specs/kick-target.toml"),
        Task::Football => include_str!("../specs/football.toml"),
        Task::Backflip => include_str!("../specs/backflip.toml"),
        Task::BoxJump => include_str!("../specs/box-jump.toml"),
        Task::Handstand => include_str!("../specs/handstand.toml"),
        Task::LogWalk => include_str!("../specs/log-walk.toml"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kick() -> String {
        bundled_text(Task::KickTarget).unwrap().to_string()
    }

    fn refused(text: &str) -> SpecError {
        TaskSpec::parse(text, "t.toml").expect_err("the spec should be refused")
    }

    /// The 1-based line of the first line containing `needle`.
    fn line_of(text: &str, needle: &str) -> usize {
        text.lines().position(|l| l.contains(needle)).unwrap() + 1
    }

    #[test]
    fn the_six_bundled_specs_load_with_three_candidates_and_round_trip() {
        for task in Task::ALL.into_iter().filter(|t| *t != Task::Flat) {
            let spec = TaskSpec::bundled(task).unwrap_or_else(|| {
                panic!(
                    "{task}: {:?}",
                    TaskSpec::parse(bundled_text(task).unwrap(), "b")
                )
            });
            assert_eq!(spec.task(), task);
            assert_eq!(spec.candidates.len(), 3, "{task}");
            assert_eq!(spec.candidates[0].name, "table-iii", "{task}");
            let again = TaskSpec::parse(&spec.to_toml(), "round-trip").unwrap();
            assert_eq!(
                again.candidates,
                spec.candidates,
                "{task}\n{}",
                spec.to_toml()
            );
            assert_eq!(again.ponr_window_s, spec.ponr_window_s);
            assert_eq!(again.outcome, spec.outcome);
            // Windows fit the bundled clip (10.4 s).
            spec.validate_for_clip(10.4).unwrap();
            assert!(spec.after_release_s() >= spec.completion_s);
        }
        assert!(TaskSpec::bundled(Task::Flat).is_none());
        assert_eq!(TaskSpec::resolve("box-jump").unwrap().task(), Task::BoxJump);
    }

    #[test]
    fn table_iii_weights_are_the_methods() {
        let w = |task: Task| -> Vec<f64> {
            TaskSpec::bundled(task).unwrap().candidates[0]
                .terms
                .iter()
                .map(|t| t.weight)
                .collect()
        };
        assert_eq!(w(Task::KickTarget), [0.10, 0.30, 0.22, 0.18, 0.15, 0.05]);
        assert_eq!(
            w(Task::Football),
            [0.12, 0.30, 0.22, 0.18, 0.14, 0.04, -0.10]
        );
        assert_eq!(
            w(Task::Backflip),
            [0.08, 0.15, 0.15, 0.18, 0.18, 0.12, 0.09, 0.05]
        );
        assert_eq!(
            w(Task::BoxJump),
            [0.15, 0.30, 0.25, 0.10, 0.10, 0.05, 0.05, -0.55, -0.10]
        );
        assert_eq!(
            w(Task::Handstand),
            [0.12, 0.15, 0.15, 0.08, 0.18, 0.22, 0.18, 0.07]
        );
        assert_eq!(w(Task::LogWalk), [0.45, 0.30, 0.15, 0.10, -0.20]);
        let bj = TaskSpec::bundled(Task::BoxJump).unwrap();
        assert!(bj.candidates[0].set_to_one_on_success);
        let ks = TaskSpec::bundled(Task::KickTarget).unwrap();
        assert_eq!(ks.candidates[0].terms[2].after, Some(Event::Strike));
    }

    #[test]
    fn unknown_terms_parameters_and_keys_are_refused_by_file_line_and_field() {
        let text = kick().replace(
            "term = \"latched\", name = \"strike\"",
            "term = \"latchd\", name = \"strike\"",
        );
        let e = refused(&text);
        assert_eq!(e.line, Some(line_of(&text, "latchd")));
        assert_eq!(e.field, "candidates[0].terms[1].term");
        let msg = e.to_string();
        assert!(
            msg.starts_with(&format!("t.toml:{}: ", line_of(&text, "latchd"))),
            "{msg}"
        );
        assert!(
            msg.contains("unknown term `latchd`") && msg.contains("approach"),
            "{msg}"
        );

        let text = kick().replace(
            "target = \"pad\", sigma_m = 0.3 },",
            "target = \"pad\", sigma = 0.3 },",
        );
        let e = refused(&text);
        assert_eq!(e.line, Some(line_of(&text, "sigma = 0.3")));
        assert!(e.message.contains("sigma"), "{e}");

        let text = kick().replace("completion_s = 2.0", "completion_s = 2.0\nhorizon = 9");
        let e = refused(&text);
        assert_eq!(e.line, Some(line_of(&text, "horizon")), "{e}");
        assert!(e.message.contains("unknown field `horizon`"), "{e}");

        let text = kick().replace("event = \"strike\" }", "event = \"goal\" }");
        let e = refused(&text);
        assert!(
            e.message.contains("unknown variant `goal`") || e.message.contains("goal"),
            "{e}"
        );
        let text = kick().replace(
            "after = \"strike\" },\n  { term = \"pelvis",
            "after = \"inversion\" },\n  { term = \"pelvis",
        );
        let e = refused(&text);
        assert_eq!(e.field, "candidates[0].terms[2].after");
        assert!(e.message.contains("belongs to backflip"), "{e}");
        let text = kick().replace(
            "target = \"pad\", sigma_m = 0.3 },",
            "target = \"ball\", sigma_m = 0.3 },",
        );
        let e = refused(&text);
        assert!(
            e.message
                .contains("target `ball` is part of the football scene"),
            "{e}"
        );
    }

    #[test]
    fn bad_weights_are_refused() {
        for (w, why) in [
            ("0.0", "non-zero"),
            ("1.5", "at most 1"),
            ("nan", "finite"),
            ("-0.3", "must be positive"),
        ] {
            let text = kick().replace("weight = 0.30, event", &format!("weight = {w}, event"));
            let e = refused(&text);
            assert_eq!(e.field, "candidates[0].terms[1].weight", "{w}: {e}");
            assert_eq!(e.line, Some(line_of(&text, "event = \"strike\" }")), "{w}");
            assert!(e.message.contains(why), "{w}: {e}");
        }
        let football = bundled_text(Task::Football).unwrap();
        let text = football.replacen("weight = -0.10", "weight = 0.10", 1);
        let e = refused(&text);
        assert!(e.message.contains("`hover` is a penalty"), "{e}");
    }

    #[test]
    fn windows_formats_and_tasks_are_checked() {
        let text = kick().replace("ponr_window_s = [2.4, 3.0]", "ponr_window_s = [3.0, 2.4]");
        let e = refused(&text);
        assert_eq!(
            (e.field.as_str(), e.line),
            ("ponr_window_s", Some(line_of(&text, "ponr_window_s =")))
        );
        let e = refused(&kick().replace("ponr_window_s = [2.4, 3.0]", "ponr_window_s = [2.4]"));
        assert!(e.message.contains("two times"), "{e}");
        let spec = TaskSpec::parse(&kick(), "k.toml").unwrap();
        let e = spec.validate_for_clip(2.9).unwrap_err();
        assert_eq!(e.line, Some(line_of(&kick(), "ponr_window_s =")));
        assert!(
            e.to_string().starts_with("k.toml:") && e.message.contains("outside the clip"),
            "{e}"
        );
        spec.validate_for_clip(3.0).unwrap();
        let e = refused(&kick().replace("tracc-task/1", "tracc-task/2"));
        assert!(
            e.field == "format" && e.message.contains("tracc-task/1"),
            "{e}"
        );
        let e = refused(&kick().replace("task = \"kick-target\"", "task = \"flat\""));
        assert!(e.message.contains("no task"), "{e}");
        let e = refused(&kick().replace("task = \"kick-target\"", "task = \"dance\""));
        assert!(e.field == "task", "{e}");
        let e = refused(&kick().replace("name = \"fast-strike\"", "name = \"table-iii\""));
        assert!(e.message.contains("names two candidates"), "{e}");
        let e = refused(&kick().replacen("name = \"two_foot_contact\"", "name = \"strike\"", 1));
        assert!(e.message.contains("names two terms"), "{e}");
        let e = refused("format = \"tracc-task/1\"\ntask = [\n");
        assert!(e.line.is_some(), "{e}");
    }
}

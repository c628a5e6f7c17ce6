// Every text the browser UI shows, defined once per language (English, German), and the
// locale's number and date formats. `setLanguage` fills `T` with one catalogue; the pages then
// call `translatePage` for the texts named in the HTML (data-t, data-ph, data-title).

const plural = (n, one, many) => (n === 1 ? one : many);

const en = {
  appName: "kneetune",
  loginTitle: "Sign in to the tuning dashboard",
  loginButton: "Sign in",
  setupTitle: "Create the first administrator",
  setupHint: "This one-time link was printed by `kneetune serve` on the clinic computer.",
  setupButton: "Create account and sign in",
  setupUsed: "This setup link was used: the dashboard is set up. Sign in with your account.",
  setupNeeded: "No account exists yet. Open the one-time setup link printed by `kneetune serve`, "
    + "or create one with `kneetune user add NAME --role admin`.",
  nameLabel: "Name",
  passwordLabel: "Password",
  passwordRule: "Password (8 or more characters)",
  logout: "Sign out",
  readOnly: "Read-only (viewer): you can watch and latch the e-stop, not change.",
  language: "Language",
  languageNames: { en: "English", de: "Deutsch" },
  navDashboard: "Dashboard",
  navSessions: "Sessions",

  estop: "E-STOP",
  estopTitle: "Latch the e-stop: torque off, passive damping",
  estopLatched: "E-STOP LATCHED — torque off, passive damping.",
  estopLatchedBy: (name, when) => `Latched by ${name} at ${when}.`,
  estopReset: "Reset e-stop",
  estopResetConfirm: "Clear the e-stop? The knee will apply torque again.",
  estopResetByTherapist: "A therapist resets it.",
  estopUnavailable: "E-STOP unavailable",
  serverDead: "The server does not answer: this page cannot stop the knee. Use the stop button on the knee "
    + "itself (hardware e-stop), then check that `kneetune serve` still runs on the clinic computer.",
  controllerDown: "No controller runs: this page cannot stop the knee. Use the stop button on the knee itself, "
    + "then restart `kneetune serve`.",
  plantNames: { sim: "simulator", hardware: "knee hardware" },
  controllerRunning: (plant) => `Controller running · ${plant}`,
  controllerAbsent: "Controller not running",
  controllerStopped: (s) => `Controller ${s}`,
  controllerStalled: (s) => `Controller stalled for ${s} s: the knee holds its last command`,
  controllerStalledBanner: "The controller is not ticking: the knee holds its last command (on the prosthesis its board "
    + "switches to passive damping after 10 ms). Use the stop button on the knee itself if the patient is at risk.",
  lifecycles: { starting: "starting", stopped: "stopped", failed: "failed", died: "stopped unexpectedly",
                running: "not answering" },
  timingOk: "Timing steady",
  timingBad: "Timing irregular: close other programs",
  timingStalled: (ms) => `Controller stalled for ${ms} ms: recorded as a safety event of the trial`,
  timingUnknown: "Timing —",
  timingTitle: (hz, p99) => `The control loop ran ${hz} times per second; 99 % of its cycles were within `
    + `${p99} µs of the 1 ms period.`,
  recorderReady: "Recorder ready",
  recorderSilent: (s) => `Recorder silent for ${s} s: trials are not being saved`,
  recorderNone: "Recorder not started: trials will not be saved",
  recording: (n) => `● Recording trial ${n}`,
  patient: (falls, fallen) => fallen
    ? `Simulated patient fell — standing up again (${falls} fall${falls === 1 ? "" : "s"})`
    : `Simulated patient · ${falls === 0 ? "no falls" : `${falls} fall${falls === 1 ? "" : "s"}`}`,
  patientTitle: "Falls of the simulated patient since the controller started",
  humracKinds: { active: "active", fading: "fading out", faded: "faded: reference invalid", off: "off" },
  humracShares: (parts, strides) => `HuMRAC ${parts}${strides ? ` (last ${strides} stride${strides === 1 ? "" : "s"})` : ""}`,
  humracNow: (kind) => `now ${kind}`,
  alarmRate: (now, base) => `${now} per stride, usual for this schedule ${base}`,
  alarmRateNew: (now) => `${now} per stride, the schedule's usual rate still being measured`,
  notRunning: (model) => `${model} gain, not running`,
  idleModel: (n, model, running) => `${n === 1 ? "This change is" : `${n} of these changes are`} to ${model}, which `
    + `does not run: ${running} runs and ignores ${n === 1 ? "it" : "them"} until you switch to ${model}.`,
  humracTitle: "What HuMRAC did over the last strides: active (the reference is valid and the adaptive moment acts), "
    + "fading out (the reference went invalid or HuMRAC was switched off: the last moment fades to zero), "
    + "faded (switched on, but the reference is invalid: no adaptive moment).",
  diskLow: (free, need) => `Disk almost full: ${free} free, a trial needs about ${need}. `
    + "Export and remove old data before the next trial.",
  streamLost: "Telemetry interrupted — reconnecting…",

  tare: "Tare IMUs",
  tareTitle: "Static calibration of the IMUs: the subject stands still and upright for a second",
  tareConfirm: "Static calibration: the subject stands still and upright, the knee straight, for one second. "
    + "It sets each thigh and shank IMU's mounting offset and gyro bias.",
  tareStart: "Tare now",
  tareRunning: "Tare running — stand still…",
  tareDone: (n) => `Tare done: ${n} IMU${n === 1 ? "" : "s"} calibrated.`,
  tarePending: "Tare started; its result will appear in the change log.",

  impedance: "Impedance model",
  viscimp: "ViscImp",
  neurimp: "NeurImp",
  humrac: "HuMRAC",
  humracOn: "HuMRAC on: adaptive moment added.",
  humracOff: "HuMRAC off.",
  humracConfirmOn: "Switch HuMRAC on? The adaptive moment is added to the impedance torque at once.",
  humracConfirmOff: "Switch HuMRAC off? Only the impedance torque remains.",
  modeConfirm: (m) => `Switch the impedance model to ${m}? It takes effect at the next entry into each state.`,

  live: "Live gait",
  kneeAngle: "Knee angle",
  reference: "Reference",
  band: "Reference ±5°",
  exitThreshold: "Exit angle of the state",
  torques: "Knee torque",
  tauTotal: "Commanded",
  tauImp: "Impedance",
  tauAdapt: "Adaptive (HuMRAC)",
  gaitStates: "Gait state",
  gaitCycle: "Knee angle over the gait cycle",
  normativeBand: (band) => `Normative ±1 SD (Schwartz 2008, ${band})`,
  normativeMean: "Normative mean",
  lastStrides: (n) => `Last ${n} strides`,
  view3d: "3D view of the legs",
  view3dUnavailable: "3D view not available on this server.",
  view3dFull: "Full screen",
  view3dLegend: "Label: gait state · θ knee angle · τ knee torque. Blue: prosthesis; knee red/blue: flexion/"
    + "extension torque; green dots: heel/toe on the ground.",
  view3dClose: "Close full screen",
  unitDeg: "deg",
  unitNm: "Nm",
  states: { 1: "1 · early-mid stance", 2: "2 · late stance", 3: "3 · swing flexion", 4: "4 · late swing" },

  gaitNow: "Gait in the last 10 s",
  cadence: "Cadence",
  cadenceUnit: "steps/min",
  strideTime: "Stride time",
  peakSwing: "Peak swing flexion",
  stanceFlexion: "Stance flexion",
  timeInStates: "Time in each state per stride",
  fsmCycles: "Strides through all four states",
  ofStrides: (k, n) => `${k} of ${n}`,
  noStrides: "No strides in the last 10 s.",
  stuck: (s, secs) => `State ${s} has not exited for ${secs} s`,
  needAbove: (x, peak) => `its exit needs θ > ${x}° and the knee peaked at ${peak}°`,
  needFlexing: (x, v, peak) => `the knee passed ${x}° (peak ${peak}°) but never while flexing faster than ${v}°/s`,
  needExtending: (x, v, peak) => `the knee passed ${x}° (peak ${peak}°) but did not turn to extension `
    + `(θ̇ < ${v}°/s) above it`,
  needBelow: (x, low) => `its exit needs θ < ${x}° and the knee came down only to ${low}°`,

  tuning: "Gain schedule",
  running: (v) => `Version ${v} runs`,
  parameter: "Parameter",
  groups: { viscimp: "ViscImp (eq. 1)", neurimp: "NeurImp (eq. 2–4)", thresholds: "Set-point and exit condition" },
  fieldLabels: {
    K: "stiffness", B: "damping", k_i: "intrinsic stiffness", b_i: "intrinsic damping",
    k_MS: "reflex (muscle-spindle) stiffness", b_MS: "reflex (muscle-spindle) damping",
    k_GTO: "Golgi-tendon force feedback gain", theta_set_deg: "set-point knee angle",
    exit_theta_deg: "exit knee angle", exit_dtheta_deg_s: "exit knee velocity",
  },
  edited: (n) => n === 1 ? "1 change not applied" : `${n} changes not applied`,
  noEdits: "No changes — the table shows what runs.",
  review: "Review & apply…",
  discard: "Discard edits",
  resetDefaults: "Table I defaults",
  undo: "Undo last change",
  nothingToUndo: "No applied gain change to undo.",
  undoReason: (id) => `undo of change #${id}`,
  applyTitle: "Apply these changes?",
  undoTitle: "Undo the last change?",
  applyHint: "Apply only while the patient stands still or sits. New gains take effect at the next entry into each state.",
  reason: "Reason (kept in the change log)",
  reasonRequired: "A reason is required: it goes into the change log.",
  applyNow: "Apply now",
  cancel: "Cancel",
  applied: (v) => `Applied — version ${v} runs.`,
  refused: "Refused — nothing was applied:",
  stale: "Someone changed the gains meanwhile. The table now shows what runs; your edits are kept where they still differ.",
  allowed: (lo, hi) => `allowed ${lo} … ${hi}`,
  cellRuns: (runs, table1) => `runs: ${runs} · Table I: ${table1}`,
  cellTable1: (table1) => `Table I: ${table1}`,
  cellName: (sym, s) => `${sym} in state ${s}`,
  notANumber: (raw) => `“${raw}” is not a number: type digits with one decimal separator, e.g. 0.5 or 0,5`,
  emptyCell: (what) => `${what} needs a number`,
  ambiguousNumber: (raw) => `“${raw}” is ambiguous: write it without a thousands separator (e.g. 1000 or 1.5)`,
  mustBe: { "<=": "at most", ">=": "at least", "<": "less than", ">": "more than" },
  outOfRange: (what, words, limit, unit, entered) => `${what} must be ${words} ${limit}${unit ? " " + unit : ""}`
    + (entered === null ? "" : `; you entered ${entered}`),
  cellsToFix: (n) => `${n} ${plural(n, "cell", "cells")} to fix before you can apply:`,
  bigChanges: "Large changes: tick each one to confirm it.",
  bigUp: (what, f, lim) => `${what} ×${f} (more than ×${lim})`,
  bigDown: (what, f, lim) => `${what} ÷${f} (more than ÷${lim})`,
  fromZero: (what) => `${what} from 0`,
  signChange: (what) => `${what} changes its sign`,
  toBound: (what, which) => `${what} to its ${which}`,
  boundNames: { min: "minimum", max: "maximum" },
  confirmIt: (text) => `I confirm: ${text}`,
  duringTrial: (n) => `Trial ${n} is recording: this change will be marked on the trial.`,
  confirmDuringTrial: (n) => `I confirm the change during trial ${n}`,

  // suggested gains (in-silico tuning on the virtual patient)
  suggestTitle: "Suggested gains",
  suggestFor: (code, id) => `for subject ${code} (session ${id}), computed on the virtual patient`,
  suggestNoSession: "Open a session on the Sessions page to suggest gains for its subject.",
  suggestButton: "Suggest gains…",
  suggestMode: "Control mode",
  suggestEvaluations: "Candidates to try",
  suggestStart: "Start the search",
  suggestCancel: "Cancel the search",
  suggestStarting: (id) => `Job ${id}: starting the virtual patient…`,
  suggestSearching: (id, done, total, best) => `Job ${id}: ${done} of ${total} candidates scored`
    + (best === null ? "" : ` · best cost ${best}`),
  suggestEta: (min) => ` · about ${min} min left`,
  suggestHeldout: (id) => `Job ${id}: re-scoring the running schedule and the proposal on walks it was not tuned on…`,
  suggestCancelling: (id) => `Job ${id}: stopping…`,
  suggestOther: (id, session) => `Job ${id} runs for session ${session}; one search runs at a time.`,
  suggestCancelled: (id) => `Job ${id} was cancelled: no proposal.`,
  suggestFailed: (id, why) => `Job ${id} did not finish: ${why}`,
  suggestDone: (id, mode, when) => `Job ${id} (${mode}) finished at ${when}.`,
  suggestCaption: "A starting point computed on a model of this patient, not a prescription: review each change, "
    + "watch the patient walk, and keep only what helps.",
  suggestPredicted: "Predicted on walks it was not tuned on",
  suggestStartCol: (v) => `at the job's start (version ${v})`,
  suggestProposalCol: "proposal",
  suggestRmse: "stance RMSE",
  suggestCycles: "full gait cycles",
  suggestFalls: "falls",
  suggestHip: "hip effort",
  suggestFallsValue: (n, walks) => `${n} in ${walks} ${plural(walks, "walk", "walks")}`,
  suggestNotImproved: "The proposal did not score better than the running schedule on those walks: consider "
    + "keeping what runs.",
  suggestNoChange: "The search found no change to propose.",
  suggestMinimum: (n, g) => `At least ${n} for this mode: fewer cannot move the search from the running schedule `
    + `(it needs ${g} rounds of candidates after it).`,
  suggestEffect: (x) => `without it the tuning cost rises by ${x}`,
  suggestEffectUnknown: "its effect alone was not measured",
  suggestLeftOut: (list) => `Left out, worth nothing on the tuning walks: ${list}.`,
  suggestNoProposal: (n, rounds, size, min, short) => `None of the ${n} candidates scored better than the running `
    + `schedule (${rounds} ${plural(rounds, "round", "rounds")} of ${size}). `
    + (short ? `A search needs at least ${min} candidates before it can move from it.` : "More candidates may still find one."),
  suggestApplied: (who, when, v) => `Applied by ${who} at ${when} as version ${v}.`,
  suggestOtherMode: (tuned, runs) => `Tuned for ${tuned} while ${runs} runs: these gains act once ${tuned} runs.`,
  suggestReview: "Review and apply…",
  suggestLoaded: (id) => `The proposal of job ${id} is in the table as edits: check them, change what you want, `
    + "then “Review & apply”.",
  suggestReason: (id) => `suggested by tuning job ${id}`,
  suggestConfirmTrial: "I confirm: start the search while the trial records",
  trialBesideTuningConfirm: "I confirm: start the trial while the search runs",
  modeNames: { neurimp: "NeurImp", viscimp: "ViscImp", "neurimp+humrac": "NeurImp + HuMRAC",
               "viscimp+humrac": "ViscImp + HuMRAC" },
  suggestLink: "Suggest gains for this subject (dashboard)",

  audit: "Change log",
  auditEmpty: "No changes yet.",
  auditApplied: "applied",
  auditNotApplied: "not applied",
  roles: { viewer: "viewer", therapist: "therapist", admin: "admin" },
  log: {
    gains: (v0, v1, parts) => `Gains, version ${v0} → ${v1}: ${parts}`,
    gainPart: (s, label, sym, a, b, unit) => `state ${s} ${label} (${sym}) ${a} → ${b}${unit ? " " + unit : ""}`,
    noValue: "no value changed",
    humrac: (on) => (on ? "HuMRAC switched on" : "HuMRAC switched off"),
    impedance: (a, b) => `Impedance model ${a} → ${b}`,
    estop: (on) => (on ? "E-stop latched" : "E-stop reset"),
    tare: "IMU tare",
    tareSegments: (list) => `IMU tare (${list})`,
    userAdd: (n, r) => `Account ${n} (${r}) added`,
    userDelete: (n) => `Account ${n} removed`,
    trialStart: (id, mode, c) => `Trial ${id} started: ${mode}, condition ${c}`,
    trialStop: (id, st) => `Trial ${id} stopped: ${st}`,
    trialAccept: (id) => `Trial ${id} accepted as walked`,
    sessionCreate: (id, p) => `Session ${id} opened (protocol ${p})`,
    sessionClose: (id) => `Session ${id} closed`,
    safety: { fall: "Simulated patient fell", "controller stall": "Controller stalled",
              "estop during trial": "E-stop during the trial", "estop latched": "E-stop latched at the end of the trial",
              "recording missing": "Recording missing", "recording cut": "Recording cut",
              "recording gap": "Recording gap", "safety flags": "Safety interventions",
              controller: "Controller refused a command" },
    safetyIn: (what, trial) => (trial ? `${what} (trial ${trial})` : `${what} (no trial running)`),
    safetyWho: "safety event",
    subjectCreate: (code) => `Subject ${code} created`,
    subjectUpdate: (id) => `Subject ${id} changed`,
    questionnaire: "Questionnaire answers entered",
    tuningStart: (job, mode) => `Gain suggestion job ${job} started (${mode})`,
    tuningCancel: (job) => `Gain suggestion job ${job} cancelled`,
    other: (a) => a,
  },

  alarms: "Safety",
  noAlarms: "No safety events.",
  events: {
    SATURATED: "Torque saturated at the limit",
    RATE_LIMITED: "Torque rate limited",
    WALL: "Knee at a range wall",
    KNEE_NONFINITE: "Knee sensor invalid",
    KNEE_STALE: "Knee sensor stale — safe damping",
    IMU_STALE: "IMU data stale — HuMRAC paused",
    ESTOP: "E-stop latched",
    OUTPUT_NONFINITE: "Invalid torque output suppressed",
    ADAPTIVE_LIMITED: "Adaptive moment limited",
    REFERENCE_INVALID: "Reference invalid",
    BOARD_ESTOP: "Hardware e-stop pressed",
    IMU_NONFINITE: "IMU data invalid",
    FALL: "Simulated patient fell",
  },

  users: "Accounts",
  addUser: "Add account",
  removeUser: "Remove",
  removeUserConfirm: (n) => `Remove the account ${n}? Its sessions end at once.`,
  userAdded: (n) => `Account ${n} added.`,
  name: "Name",
  password: "Password",
  role: "Role",

  errors: {
    network: "The dashboard server does not answer. Check that `kneetune serve` runs.",
    401: "Your session ended — sign in again.",
    403: "Not allowed for your role.",
    409: "Conflict",
    429: "Too many attempts",
    503: "The controller is not running.",
    status: (n) => `Error ${n}`,
  },

  // the sessions page
  sessionsTitle: "kneetune: sessions",
  subjects: "Subjects",
  newSubject: "New subject",
  subjectCode: "Code (pseudonym, no names)",
  heightM: "Height (m)",
  massKg: "Mass (kg)",
  prostheticSide: "Prosthetic side",
  sides: { right: "right", left: "left" },
  amputationLevel: "Amputation level",
  amputationExample: "e.g. knee disarticulation",
  notes: "Notes",
  createSubject: "Create subject",
  noSubjects: "No subjects yet.",
  sessionsOf: "Sessions of",
  newSession: "New session",
  protocol: "Protocol",
  randomise: "randomise the order of conditions and modes",
  blinded: "blinded (the subject is not told which mode)",
  seedOptional: "Seed (optional)",
  startSession: "Start session",
  trials: "Trials",
  reportAndExports: "Report and exports",
  referenceLabel: "Reference",
  refRecorded: "recorded (what the controller ran with)",
  refNormative: "normative (Schwartz 2008 mean)",
  buildReport: "Build report",
  subjectFacts: (h, m, side, level) => `${h} m, ${m} kg, prosthesis ${side}, ${level}`,
  sessionItem: (id, when, protocol) => `Session ${id} · ${when} · ${protocol}`,
  closedTag: " · closed",
  runTitle: (id, code, title) => `Session ${id} · ${code} · ${title}`,
  orderRandom: (seed) => `randomised (seed ${seed})`,
  orderListed: "order as listed",
  blindedTag: " · blinded",
  conditionsList: (list) => ` · conditions ${list}`,
  stepQuestionnaire: (c) => `Questionnaire (condition ${c})`,
  stepFamiliarisation: (mode) => `Familiarisation: ${mode}`,
  stepWalk: (c, slot, mode) => `Condition ${c}, mode ${slot}: ${mode}`,
  doNotTell: " (do not tell the subject)",
  atLeast: (t) => ` · ≥ ${t}`,
  trialHead: { trial: "Trial", condition: "Condition / slot", mode: "Mode", status: "Status", duration: "Duration",
               marks: "Marks", exports: "Exports" },
  trialStatus: { running: "running", done: "done", aborted: "aborted" },
  markEstop: "E-stop during the trial",
  markGains: (n) => `${n} ${plural(n, "change", "changes")} of gains or mode during the trial`,
  markShort: "shorter than the minimum",
  markAccepted: (by) => `accepted by ${by}`,
  stepStaysDue: "its step stays due",
  stepRedone: (id) => `its step walked again in trial #${id}`,
  estopWasReset: "An e-stop was latched during this trial and has been reset: the knee gives torque again. Stop "
    + "the trial; its step stays due unless you accept it.",
  acceptTrial: "Accept anyway",
  acceptTitle: (id) => `Accept trial ${id} as walked?`,
  acceptHint: "The step then counts as done although the trial was short or saw an e-stop. Say why.",
  walking: (step) => `Walking: ${step}`,
  minReached: "Minimum time reached: stop when ready.",
  toMinimum: (rem, min) => `${rem} to the minimum of ${min}`,
  stopTrial: "Stop trial",
  abortTrial: "Abort trial",
  abortReason: "aborted by the therapist",
  earlyStopTitle: "Stop before the minimum time?",
  earlyStopHint: (el, min) => `Walked ${el} of the minimum ${min}. The step stays due (walk it again) unless you `
    + "accept this trial.",
  stopWalkAgain: "Stop, walk again later",
  stopAccept: "Stop and accept the trial",
  earlyAcceptReason: "stopped early, accepted by the therapist",
  estopInTrial: "E-stop latched during this trial: the knee is passive. Stop the trial; its step stays due "
    + "unless you accept it.",
  protocolComplete: "Protocol complete.",
  closedAt: (w) => `Closed ${w}.`,
  buildThenClose: "Build the report below; close the session when nothing more is to be recorded.",
  endEarly: "End session early…",
  endEarlyConfirm: (steps) => `End the session now? Steps ${steps} are not done: they stay in the report as not done.`,
  endedEarly: (steps) => `Session ended early: steps ${steps} not done.`,
  modeStays: (mode) => `After closing, the knee keeps running ${mode}, the mode it runs now; switch it on the `
    + "dashboard if the patient walks on.",
  modeChoice: (now, start) => `The knee runs ${now} now; the session started with ${start}. Keep ${now}, or `
    + `return to ${start} as the session closes?`,
  closeReturn: (mode) => `Close, return to ${mode}`,
  closeKeep: (mode) => `Close, keep ${mode}`,
  closeSession: "Close session",
  closeConfirm: "Close this session? No more trials or answers can be added to it.",
  next: (s) => `Next: ${s}`,
  then: (s) => `Then: ${s}`,
  startTrial: "Start trial",
  openQuestionnaire: "Open questionnaire",
  answersSaved: "Answers saved.",
  reportDone: (s) => `done in ${s} s`,
  reportFailed: "the report failed",
  reportHtml: "Report (HTML)",
  reportPdf: "Report (PDF)",
  archive: "De-identified archive (zip)",
  archiveBuild: "Build de-identified archive",
  archiveFailed: "the archive failed",
  // a background job's step as the server names it (sessions/report.py, sessions/export.py); see jobStep
  jobSteps: { queued: "queued", "reading the session": "reading the session", tables: "tables",
              "audit log": "audit log", done: "done", analysing: (id) => `analysing trial ${id}`,
              trial: (id) => `trial ${id}`, figure: (c) => `figure ${c}` },
  sessionNotes: "Session notes",
  subjectNotes: "Subject notes",
  saveNotes: "Save notes",
  notesEditedBy: (name, w) => `last edited by ${name}, ${w}`,
  notesSaved: "Notes saved.",

  // the questionnaire
  qCondition: (c, first, second) => `Condition ${c}: ${first}, then ${second}`,
  qBlinded: " (blinded)",
  qAnsweredBefore: " · answered before: this replaces it",
  qOptional: " (optional)",
  na: "n/a",
  notAnswered: "not answered",
  saveAnswers: "Save answers",
  qToFix: (n) => `${n} ${plural(n, "answer", "answers")} to fix`,
  qRequired: (id, na) => `Question ${id} needs an answer${na ? ", or n/a if it does not apply" : ""}.`,
};

const de = {
  appName: "kneetune",
  loginTitle: "Am Tuning-Dashboard anmelden",
  loginButton: "Anmelden",
  setupTitle: "Ersten Administrator anlegen",
  setupHint: "Diesen einmaligen Link hat `kneetune serve` auf dem Klinikrechner ausgegeben.",
  setupButton: "Konto anlegen und anmelden",
  setupUsed: "Dieser Einrichtungslink wurde schon benutzt: das Dashboard ist eingerichtet. Melden Sie sich mit Ihrem Konto an.",
  setupNeeded: "Es gibt noch kein Konto. Öffnen Sie den einmaligen Einrichtungslink von `kneetune serve` "
    + "oder legen Sie eines an mit `kneetune user add NAME --role admin`.",
  nameLabel: "Name",
  passwordLabel: "Passwort",
  passwordRule: "Passwort (mindestens 8 Zeichen)",
  logout: "Abmelden",
  readOnly: "Nur Ansicht (Betrachter): Sie können zusehen und den Not-Halt auslösen, aber nichts ändern.",
  language: "Sprache",
  languageNames: { en: "English", de: "Deutsch" },
  navDashboard: "Dashboard",
  navSessions: "Sitzungen",

  estop: "NOT-HALT",
  estopTitle: "Not-Halt auslösen: kein Drehmoment, passive Dämpfung",
  estopLatched: "NOT-HALT AKTIV — kein Drehmoment, passive Dämpfung.",
  estopLatchedBy: (name, when) => `Ausgelöst von ${name} um ${when}.`,
  estopReset: "Not-Halt zurücksetzen",
  estopResetConfirm: "Not-Halt aufheben? Das Knie gibt dann wieder Drehmoment.",
  estopResetByTherapist: "Zurücksetzen kann eine Therapeutin oder ein Therapeut.",
  estopUnavailable: "NOT-HALT nicht verfügbar",
  serverDead: "Der Server antwortet nicht: diese Seite kann das Knie nicht stoppen. Benutzen Sie den Stopp-Knopf "
    + "am Knie selbst (Hardware-Not-Halt) und prüfen Sie dann, ob `kneetune serve` auf dem Klinikrechner läuft.",
  controllerDown: "Es läuft keine Regelung: diese Seite kann das Knie nicht stoppen. Benutzen Sie den Stopp-Knopf "
    + "am Knie selbst und starten Sie `kneetune serve` neu.",
  plantNames: { sim: "Simulator", hardware: "Knie-Hardware" },
  controllerRunning: (plant) => `Regelung läuft · ${plant}`,
  controllerAbsent: "Regelung läuft nicht",
  controllerStopped: (s) => `Regelung ${s}`,
  controllerStalled: (s) => `Regelung steht seit ${s} s still: das Knie hält seinen letzten Befehl`,
  controllerStalledBanner: "Die Regelung taktet nicht: das Knie hält seinen letzten Befehl (an der Prothese schaltet "
    + "die Platine nach 10 ms auf passive Dämpfung). Benutzen Sie bei Gefahr den Stopp-Knopf am Knie selbst.",
  lifecycles: { starting: "startet", stopped: "gestoppt", failed: "fehlgeschlagen", died: "unerwartet beendet",
                running: "antwortet nicht" },
  timingOk: "Takt stabil",
  timingBad: "Takt unregelmäßig: andere Programme schließen",
  timingStalled: (ms) => `Regelung stand ${ms} ms still: als Sicherheitsereignis des Versuchs erfasst`,
  timingUnknown: "Takt —",
  timingTitle: (hz, p99) => `Der Regelkreis lief ${hz}-mal pro Sekunde; 99 % seiner Zyklen lagen innerhalb von `
    + `${p99} µs um die Periode von 1 ms.`,
  recorderReady: "Aufzeichnung bereit",
  recorderSilent: (s) => `Aufzeichnung seit ${s} s stumm: Versuche werden nicht gespeichert`,
  recorderNone: "Aufzeichnung nicht gestartet: Versuche werden nicht gespeichert",
  recording: (n) => `● Versuch ${n} wird aufgezeichnet`,
  patient: (falls, fallen) => fallen
    ? `Simulierte Person gestürzt — steht wieder auf (${falls} ${falls === 1 ? "Sturz" : "Stürze"})`
    : `Simulierte Person · ${falls === 0 ? "keine Stürze" : `${falls} ${falls === 1 ? "Sturz" : "Stürze"}`}`,
  patientTitle: "Stürze der simulierten Person seit dem Start des Reglers",
  humracKinds: { active: "aktiv", fading: "blendet aus", faded: "ausgeblendet: Referenz ungültig", off: "aus" },
  humracShares: (parts, strides) => `HuMRAC ${parts}${strides ? ` (letzte ${strides} ${strides === 1 ? "Doppelschritt" : "Doppelschritte"})` : ""}`,
  humracNow: (kind) => `jetzt ${kind}`,
  alarmRate: (now, base) => `${now} pro Doppelschritt, üblich für diesen Plan ${base}`,
  alarmRateNew: (now) => `${now} pro Doppelschritt, die übliche Rate des Plans wird noch gemessen`,
  notRunning: (model) => `${model}-Verstärkung, läuft nicht`,
  idleModel: (n, model, running) => `${n === 1 ? "Diese Änderung betrifft" : `${n} dieser Änderungen betreffen`} `
    + `${model}, das nicht läuft: ${running} läuft und übergeht sie, bis Sie auf ${model} umschalten.`,
  humracTitle: "Was HuMRAC in den letzten Doppelschritten tat: aktiv (die Referenz ist gültig, das adaptive Moment "
    + "wirkt), blendet aus (die Referenz wurde ungültig oder HuMRAC wurde ausgeschaltet: das letzte Moment geht auf "
    + "null), ausgeblendet (eingeschaltet, aber die Referenz ist ungültig: kein adaptives Moment).",
  diskLow: (free, need) => `Speicher fast voll: ${free} frei, ein Versuch braucht etwa ${need}. `
    + "Exportieren und entfernen Sie alte Daten vor dem nächsten Versuch.",
  streamLost: "Telemetrie unterbrochen — verbinde neu…",

  tare: "IMUs tarieren",
  tareTitle: "Statische Kalibrierung der IMUs: die Person steht eine Sekunde still und aufrecht",
  tareConfirm: "Statische Kalibrierung: die Person steht eine Sekunde still und aufrecht, das Knie gestreckt. "
    + "Dabei werden Montageversatz und Gyro-Offset jeder Oberschenkel- und Unterschenkel-IMU bestimmt.",
  tareStart: "Jetzt tarieren",
  tareRunning: "Tarierung läuft — bitte stillstehen…",
  tareDone: (n) => `Tarierung fertig: ${n} IMU${n === 1 ? "" : "s"} kalibriert.`,
  tarePending: "Tarierung gestartet; das Ergebnis erscheint im Änderungsprotokoll.",

  impedance: "Impedanzmodell",
  viscimp: "ViscImp",
  neurimp: "NeurImp",
  humrac: "HuMRAC",
  humracOn: "HuMRAC an: adaptives Moment wird addiert.",
  humracOff: "HuMRAC aus.",
  humracConfirmOn: "HuMRAC einschalten? Das adaptive Moment wird sofort zum Impedanzmoment addiert.",
  humracConfirmOff: "HuMRAC ausschalten? Es bleibt nur das Impedanzmoment.",
  modeConfirm: (m) => `Impedanzmodell auf ${m} umschalten? Es wirkt ab dem nächsten Eintritt in jeden Zustand.`,

  live: "Gang live",
  kneeAngle: "Kniewinkel",
  reference: "Referenz",
  band: "Referenz ±5°",
  exitThreshold: "Austrittswinkel des Zustands",
  torques: "Kniemoment",
  tauTotal: "Kommandiert",
  tauImp: "Impedanz",
  tauAdapt: "Adaptiv (HuMRAC)",
  gaitStates: "Gangzustand",
  gaitCycle: "Kniewinkel über den Gangzyklus",
  normativeBand: (band) => `Normbereich ±1 SD (Schwartz 2008, ${band})`,
  normativeMean: "Normmittelwert",
  lastStrides: (n) => `Letzte ${n} Doppelschritte`,
  view3d: "3D-Ansicht der Beine",
  view3dUnavailable: "3D-Ansicht auf diesem Server nicht verfügbar.",
  view3dFull: "Vollbild",
  view3dLegend: "Beschriftung: Gangzustand · θ Kniewinkel · τ Kniemoment. Blau: Prothese; Knie rot/blau: Beuge-/"
    + "Streckmoment; grüne Punkte: Ferse/Zehen am Boden.",
  view3dClose: "Vollbild schließen",
  unitDeg: "Grad",
  unitNm: "Nm",
  states: { 1: "1 · frühe–mittlere Standphase", 2: "2 · späte Standphase", 3: "3 · Schwungflexion",
            4: "4 · späte Schwungphase" },

  gaitNow: "Gang der letzten 10 s",
  cadence: "Kadenz",
  cadenceUnit: "Schritte/min",
  strideTime: "Doppelschrittdauer",
  peakSwing: "Maximale Schwungflexion",
  stanceFlexion: "Standphasenflexion",
  timeInStates: "Zeit je Zustand pro Doppelschritt",
  fsmCycles: "Doppelschritte durch alle vier Zustände",
  ofStrides: (k, n) => `${k} von ${n}`,
  noStrides: "Keine Doppelschritte in den letzten 10 s.",
  stuck: (s, secs) => `Zustand ${s} wurde seit ${secs} s nicht verlassen`,
  needAbove: (x, peak) => `zum Austritt braucht es θ > ${x}°, das Knie erreichte höchstens ${peak}°`,
  needFlexing: (x, v, peak) => `das Knie überschritt ${x}° (Maximum ${peak}°), aber nie bei einer Beugung schneller `
    + `als ${v}°/s`,
  needExtending: (x, v, peak) => `das Knie überschritt ${x}° (Maximum ${peak}°), begann darüber aber nicht zu `
    + `strecken (θ̇ < ${v}°/s)`,
  needBelow: (x, low) => `zum Austritt braucht es θ < ${x}°, das Knie kam nur bis ${low}° herunter`,

  tuning: "Verstärkungsplan",
  running: (v) => `Version ${v} läuft`,
  parameter: "Parameter",
  groups: { viscimp: "ViscImp (Gl. 1)", neurimp: "NeurImp (Gl. 2–4)", thresholds: "Sollwinkel und Austrittsbedingung" },
  fieldLabels: {
    K: "Steifigkeit", B: "Dämpfung", k_i: "intrinsische Steifigkeit", b_i: "intrinsische Dämpfung",
    k_MS: "Reflex-Steifigkeit (Muskelspindel)", b_MS: "Reflex-Dämpfung (Muskelspindel)",
    k_GTO: "Verstärkung der Golgi-Sehnen-Kraftrückführung", theta_set_deg: "Soll-Kniewinkel",
    exit_theta_deg: "Austritts-Kniewinkel", exit_dtheta_deg_s: "Austritts-Kniegeschwindigkeit",
  },
  edited: (n) => n === 1 ? "1 Änderung nicht angewendet" : `${n} Änderungen nicht angewendet`,
  noEdits: "Keine Änderungen — die Tabelle zeigt, was läuft.",
  review: "Prüfen & anwenden…",
  discard: "Änderungen verwerfen",
  resetDefaults: "Standardwerte (Tabelle I)",
  undo: "Letzte Änderung zurücknehmen",
  nothingToUndo: "Keine angewendete Änderung zum Zurücknehmen.",
  undoReason: (id) => `Rücknahme der Änderung #${id}`,
  applyTitle: "Diese Änderungen anwenden?",
  undoTitle: "Letzte Änderung zurücknehmen?",
  applyHint: "Nur anwenden, während die Person still steht oder sitzt. Neue Werte wirken ab dem nächsten Eintritt "
    + "in jeden Zustand.",
  reason: "Begründung (wird im Änderungsprotokoll gespeichert)",
  reasonRequired: "Eine Begründung ist nötig: sie kommt ins Änderungsprotokoll.",
  applyNow: "Jetzt anwenden",
  cancel: "Abbrechen",
  applied: (v) => `Angewendet — Version ${v} läuft.`,
  refused: "Abgelehnt — nichts wurde angewendet:",
  stale: "Jemand hat die Werte inzwischen geändert. Die Tabelle zeigt jetzt, was läuft; Ihre Änderungen bleiben, "
    + "wo sie noch abweichen.",
  allowed: (lo, hi) => `erlaubt ${lo} … ${hi}`,
  cellRuns: (runs, table1) => `läuft: ${runs} · Tabelle I: ${table1}`,
  cellTable1: (table1) => `Tabelle I: ${table1}`,
  cellName: (sym, s) => `${sym} in Zustand ${s}`,
  notANumber: (raw) => `„${raw}“ ist keine Zahl: Ziffern mit einem Dezimaltrennzeichen eingeben, z. B. 0,5 oder 0.5`,
  emptyCell: (what) => `${what} braucht eine Zahl`,
  ambiguousNumber: (raw) => `„${raw}“ ist mehrdeutig: ohne Tausendertrennzeichen schreiben (z. B. 1000 oder 1,5)`,
  mustBe: { "<=": "höchstens", ">=": "mindestens", "<": "kleiner als", ">": "größer als" },
  outOfRange: (what, words, limit, unit, entered) => `${what} darf ${words} ${limit}${unit ? " " + unit : ""} sein`
    + (entered === null ? "" : `; eingegeben: ${entered}`),
  cellsToFix: (n) => `${n} ${plural(n, "Zelle", "Zellen")} zu korrigieren, bevor Sie anwenden können:`,
  bigChanges: "Große Änderungen: bitte jede einzeln bestätigen.",
  bigUp: (what, f, lim) => `${what} ×${f} (mehr als ×${lim})`,
  bigDown: (what, f, lim) => `${what} ÷${f} (mehr als ÷${lim})`,
  fromZero: (what) => `${what} von 0 aus`,
  signChange: (what) => `${what} wechselt das Vorzeichen`,
  toBound: (what, which) => `${what} auf sein ${which}`,
  boundNames: { min: "Minimum", max: "Maximum" },
  confirmIt: (text) => `Ich bestätige: ${text}`,
  duringTrial: (n) => `Versuch ${n} wird aufgezeichnet: diese Änderung wird am Versuch vermerkt.`,
  confirmDuringTrial: (n) => `Ich bestätige die Änderung während Versuch ${n}`,

  // Verstärkungsvorschläge (In-silico-Optimierung an der virtuellen Person)
  suggestTitle: "Vorgeschlagene Verstärkungen",
  suggestFor: (code, id) => `für Proband ${code} (Sitzung ${id}), berechnet an der virtuellen Person`,
  suggestNoSession: "Öffnen Sie auf der Seite Sitzungen eine Sitzung, um Verstärkungen für ihren Probanden vorzuschlagen.",
  suggestButton: "Verstärkungen vorschlagen…",
  suggestMode: "Regelungsmodus",
  suggestEvaluations: "Zu prüfende Kandidaten",
  suggestStart: "Suche starten",
  suggestCancel: "Suche abbrechen",
  suggestStarting: (id) => `Auftrag ${id}: die virtuelle Person startet…`,
  suggestSearching: (id, done, total, best) => `Auftrag ${id}: ${done} von ${total} Kandidaten bewertet`
    + (best === null ? "" : ` · beste Kosten ${best}`),
  suggestEta: (min) => ` · noch etwa ${min} min`,
  suggestHeldout: (id) => `Auftrag ${id}: laufender Plan und Vorschlag werden auf nicht zur Optimierung genutzten `
    + "Gängen neu bewertet…",
  suggestCancelling: (id) => `Auftrag ${id}: wird angehalten…`,
  suggestOther: (id, session) => `Auftrag ${id} läuft für Sitzung ${session}; es läuft immer nur eine Suche.`,
  suggestCancelled: (id) => `Auftrag ${id} wurde abgebrochen: kein Vorschlag.`,
  suggestFailed: (id, why) => `Auftrag ${id} wurde nicht fertig: ${why}`,
  suggestDone: (id, mode, when) => `Auftrag ${id} (${mode}) fertig um ${when}.`,
  suggestCaption: "Ein Ausgangspunkt, berechnet an einem Modell dieses Patienten, keine Verordnung: prüfen Sie "
    + "jede Änderung, beobachten Sie den Patienten beim Gehen und behalten Sie nur, was hilft.",
  suggestPredicted: "Vorhergesagt auf Gängen, die nicht zur Optimierung dienten",
  suggestStartCol: (v) => `beim Start des Auftrags (Version ${v})`,
  suggestProposalCol: "Vorschlag",
  suggestRmse: "Stand-RMSE",
  suggestCycles: "vollständige Gangzyklen",
  suggestFalls: "Stürze",
  suggestHip: "Hüftaufwand",
  suggestFallsValue: (n, walks) => `${n} in ${walks} ${plural(walks, "Gang", "Gängen")}`,
  suggestNotImproved: "Der Vorschlag schnitt auf diesen Gängen nicht besser ab als der laufende Plan: behalten Sie "
    + "eher, was läuft.",
  suggestNoChange: "Die Suche fand keine Änderung zum Vorschlagen.",
  suggestMinimum: (n, g) => `Mindestens ${n} für diesen Modus: weniger bewegen die Suche nicht vom laufenden Plan weg `
    + `(sie braucht danach ${g} Runden von Kandidaten).`,
  suggestEffect: (x) => `ohne sie steigen die Optimierungskosten um ${x}`,
  suggestEffectUnknown: "ihre Wirkung allein wurde nicht gemessen",
  suggestLeftOut: (list) => `Weggelassen, auf den Optimierungsgängen ohne Wirkung: ${list}.`,
  suggestNoProposal: (n, rounds, size, min, short) => `Keiner der ${n} Kandidaten schnitt besser ab als der laufende `
    + `Plan (${rounds} ${plural(rounds, "Runde", "Runden")} zu je ${size}). `
    + (short ? `Eine Suche braucht mindestens ${min} Kandidaten, um sich von ihm wegzubewegen.`
      : "Mehr Kandidaten finden vielleicht noch einen."),
  suggestApplied: (who, when, v) => `Angewendet von ${who} um ${when} als Version ${v}.`,
  suggestOtherMode: (tuned, runs) => `Abgestimmt für ${tuned}, während ${runs} läuft: diese Verstärkungen wirken, `
    + `sobald ${tuned} läuft.`,
  suggestReview: "Prüfen und anwenden…",
  suggestLoaded: (id) => `Der Vorschlag von Auftrag ${id} steht als Änderungen in der Tabelle: prüfen Sie sie, `
    + "ändern Sie, was Sie möchten, dann „Prüfen & anwenden“.",
  suggestReason: (id) => `vorgeschlagen von Vorschlagsauftrag ${id}`,
  suggestConfirmTrial: "Ich bestätige: die Suche starten, während der Versuch aufzeichnet",
  trialBesideTuningConfirm: "Ich bestätige: den Versuch starten, während die Suche läuft",
  modeNames: { neurimp: "NeurImp", viscimp: "ViscImp", "neurimp+humrac": "NeurImp + HuMRAC",
               "viscimp+humrac": "ViscImp + HuMRAC" },
  suggestLink: "Verstärkungen für diesen Probanden vorschlagen (Dashboard)",

  audit: "Änderungsprotokoll",
  auditEmpty: "Noch keine Änderungen.",
  auditApplied: "angewendet",
  auditNotApplied: "nicht angewendet",
  roles: { viewer: "Betrachter", therapist: "Therapeut/in", admin: "Administrator" },
  log: {
    gains: (v0, v1, parts) => `Verstärkungen, Version ${v0} → ${v1}: ${parts}`,
    gainPart: (s, label, sym, a, b, unit) => `Zustand ${s} ${label} (${sym}) ${a} → ${b}${unit ? " " + unit : ""}`,
    noValue: "kein Wert geändert",
    humrac: (on) => (on ? "HuMRAC eingeschaltet" : "HuMRAC ausgeschaltet"),
    impedance: (a, b) => `Impedanzmodell ${a} → ${b}`,
    estop: (on) => (on ? "Not-Halt ausgelöst" : "Not-Halt zurückgesetzt"),
    tare: "IMU-Tarierung",
    tareSegments: (list) => `IMU-Tarierung (${list})`,
    userAdd: (n, r) => `Konto ${n} (${r}) angelegt`,
    userDelete: (n) => `Konto ${n} entfernt`,
    trialStart: (id, mode, c) => `Versuch ${id} gestartet: ${mode}, Bedingung ${c}`,
    trialStop: (id, st) => `Versuch ${id} beendet: ${st}`,
    trialAccept: (id) => `Versuch ${id} als gegangen akzeptiert`,
    sessionCreate: (id, p) => `Sitzung ${id} eröffnet (Protokoll ${p})`,
    sessionClose: (id) => `Sitzung ${id} abgeschlossen`,
    safety: { fall: "Simulierte Person gestürzt", "controller stall": "Regelung stockte",
              "estop during trial": "Not-Halt während des Versuchs", "estop latched": "Not-Halt am Ende des Versuchs ausgelöst",
              "recording missing": "Aufzeichnung fehlt", "recording cut": "Aufzeichnung abgebrochen",
              "recording gap": "Lücke in der Aufzeichnung", "safety flags": "Sicherheitseingriffe",
              controller: "Regelung lehnte einen Befehl ab" },
    safetyIn: (what, trial) => (trial ? `${what} (Versuch ${trial})` : `${what} (kein Versuch lief)`),
    safetyWho: "Sicherheitsereignis",
    subjectCreate: (code) => `Person ${code} angelegt`,
    subjectUpdate: (id) => `Person ${id} geändert`,
    questionnaire: "Fragebogenantworten erfasst",
    tuningStart: (job, mode) => `Verstärkungsvorschlag Auftrag ${job} gestartet (${mode})`,
    tuningCancel: (job) => `Verstärkungsvorschlag Auftrag ${job} abgebrochen`,
    other: (a) => a,
  },

  alarms: "Sicherheit",
  noAlarms: "Keine Sicherheitsereignisse.",
  events: {
    SATURATED: "Drehmoment an der Grenze begrenzt",
    RATE_LIMITED: "Drehmomentanstieg begrenzt",
    WALL: "Knie am Bewegungsanschlag",
    KNEE_NONFINITE: "Kniesensor ungültig",
    KNEE_STALE: "Kniesensor veraltet — sichere Dämpfung",
    IMU_STALE: "IMU-Daten veraltet — HuMRAC pausiert",
    ESTOP: "Not-Halt ausgelöst",
    OUTPUT_NONFINITE: "Ungültiges Drehmoment unterdrückt",
    ADAPTIVE_LIMITED: "Adaptives Moment begrenzt",
    REFERENCE_INVALID: "Referenz ungültig",
    BOARD_ESTOP: "Hardware-Not-Halt gedrückt",
    IMU_NONFINITE: "IMU-Daten ungültig",
    FALL: "Simulierte Person gestürzt",
  },

  users: "Konten",
  addUser: "Konto hinzufügen",
  removeUser: "Entfernen",
  removeUserConfirm: (n) => `Konto ${n} entfernen? Seine Anmeldungen enden sofort.`,
  userAdded: (n) => `Konto ${n} hinzugefügt.`,
  name: "Name",
  password: "Passwort",
  role: "Rolle",

  errors: {
    network: "Der Dashboard-Server antwortet nicht. Prüfen Sie, ob `kneetune serve` läuft.",
    401: "Ihre Anmeldung ist abgelaufen — bitte neu anmelden.",
    403: "Für Ihre Rolle nicht erlaubt.",
    409: "Konflikt",
    429: "Zu viele Versuche",
    503: "Die Regelung läuft nicht.",
    status: (n) => `Fehler ${n}`,
  },

  sessionsTitle: "kneetune: Sitzungen",
  subjects: "Personen",
  newSubject: "Neue Person",
  subjectCode: "Code (Pseudonym, keine Namen)",
  heightM: "Größe (m)",
  massKg: "Masse (kg)",
  prostheticSide: "Prothesenseite",
  sides: { right: "rechts", left: "links" },
  amputationLevel: "Amputationshöhe",
  amputationExample: "z. B. Knieexartikulation",
  notes: "Notizen",
  createSubject: "Person anlegen",
  noSubjects: "Noch keine Personen.",
  sessionsOf: "Sitzungen von",
  newSession: "Neue Sitzung",
  protocol: "Protokoll",
  randomise: "Reihenfolge der Bedingungen und Modi zufällig",
  blinded: "verblindet (die Person erfährt den Modus nicht)",
  seedOptional: "Startwert (optional)",
  startSession: "Sitzung starten",
  trials: "Versuche",
  reportAndExports: "Bericht und Exporte",
  referenceLabel: "Referenz",
  refRecorded: "aufgezeichnet (womit die Regelung lief)",
  refNormative: "normativ (Mittelwert Schwartz 2008)",
  buildReport: "Bericht erstellen",
  subjectFacts: (h, m, side, level) => `${h} m, ${m} kg, Prothese ${side}, ${level}`,
  sessionItem: (id, when, protocol) => `Sitzung ${id} · ${when} · ${protocol}`,
  closedTag: " · abgeschlossen",
  runTitle: (id, code, title) => `Sitzung ${id} · ${code} · ${title}`,
  orderRandom: (seed) => `zufällige Reihenfolge (Startwert ${seed})`,
  orderListed: "Reihenfolge wie aufgeführt",
  blindedTag: " · verblindet",
  conditionsList: (list) => ` · Bedingungen ${list}`,
  stepQuestionnaire: (c) => `Fragebogen (Bedingung ${c})`,
  stepFamiliarisation: (mode) => `Eingewöhnung: ${mode}`,
  stepWalk: (c, slot, mode) => `Bedingung ${c}, Modus ${slot}: ${mode}`,
  doNotTell: " (der Person nicht sagen)",
  atLeast: (t) => ` · ≥ ${t}`,
  trialHead: { trial: "Versuch", condition: "Bedingung / Platz", mode: "Modus", status: "Status", duration: "Dauer",
               marks: "Vermerke", exports: "Exporte" },
  trialStatus: { running: "läuft", done: "fertig", aborted: "abgebrochen" },
  markEstop: "Not-Halt während des Versuchs",
  markGains: (n) => `${n} ${plural(n, "Änderung", "Änderungen")} von Verstärkungen oder Modus während des Versuchs`,
  markShort: "kürzer als das Minimum",
  markAccepted: (by) => `akzeptiert von ${by}`,
  stepStaysDue: "sein Schritt bleibt offen",
  stepRedone: (id) => `sein Schritt wurde in Versuch #${id} erneut gegangen`,
  estopWasReset: "Während dieses Versuchs wurde ein Not-Halt ausgelöst und zurückgesetzt: das Knie gibt wieder "
    + "Drehmoment. Beenden Sie den Versuch; sein Schritt bleibt offen, außer Sie akzeptieren ihn.",
  acceptTrial: "Trotzdem akzeptieren",
  acceptTitle: (id) => `Versuch ${id} als gegangen akzeptieren?`,
  acceptHint: "Der Schritt gilt dann als erledigt, obwohl der Versuch kurz war oder einen Not-Halt hatte. "
    + "Bitte begründen.",
  walking: (step) => `Gehen: ${step}`,
  minReached: "Mindestzeit erreicht: beenden, wenn bereit.",
  toMinimum: (rem, min) => `noch ${rem} bis zum Minimum von ${min}`,
  stopTrial: "Versuch beenden",
  abortTrial: "Versuch abbrechen",
  abortReason: "von der Therapeutin / dem Therapeuten abgebrochen",
  earlyStopTitle: "Vor der Mindestzeit beenden?",
  earlyStopHint: (el, min) => `${el} von mindestens ${min} gegangen. Der Schritt bleibt offen (erneut gehen), `
    + "außer Sie akzeptieren diesen Versuch.",
  stopWalkAgain: "Beenden, später erneut gehen",
  stopAccept: "Beenden und Versuch akzeptieren",
  earlyAcceptReason: "früh beendet, von der Therapeutin / dem Therapeuten akzeptiert",
  estopInTrial: "Not-Halt während dieses Versuchs: das Knie ist passiv. Beenden Sie den Versuch; sein Schritt "
    + "bleibt offen, außer Sie akzeptieren ihn.",
  protocolComplete: "Protokoll abgeschlossen.",
  closedAt: (w) => `Abgeschlossen ${w}.`,
  buildThenClose: "Erstellen Sie unten den Bericht; schließen Sie die Sitzung, wenn nichts mehr aufzuzeichnen ist.",
  endEarly: "Sitzung vorzeitig beenden…",
  endEarlyConfirm: (steps) => `Sitzung jetzt beenden? Die Schritte ${steps} sind nicht erledigt: Der Bericht führt sie `
    + "als nicht erledigt.",
  endedEarly: (steps) => `Sitzung vorzeitig beendet: Schritte ${steps} nicht erledigt.`,
  modeStays: (mode) => `Nach dem Abschließen läuft das Knie weiter mit ${mode}, dem jetzigen Modus; schalten Sie ihn `
    + "im Dashboard um, falls die Person weitergeht.",
  modeChoice: (now, start) => `Das Knie läuft jetzt mit ${now}; die Sitzung begann mit ${start}. Beim Abschließen `
    + `${now} beibehalten oder zu ${start} zurückkehren?`,
  closeReturn: (mode) => `Abschließen, zurück zu ${mode}`,
  closeKeep: (mode) => `Abschließen, ${mode} beibehalten`,
  closeSession: "Sitzung abschließen",
  closeConfirm: "Diese Sitzung abschließen? Danach können keine Versuche oder Antworten mehr hinzukommen.",
  next: (s) => `Als Nächstes: ${s}`,
  then: (s) => `Danach: ${s}`,
  startTrial: "Versuch starten",
  openQuestionnaire: "Fragebogen öffnen",
  answersSaved: "Antworten gespeichert.",
  reportDone: (s) => `fertig in ${s} s`,
  reportFailed: "der Bericht ist fehlgeschlagen",
  reportHtml: "Bericht (HTML)",
  reportPdf: "Bericht (PDF)",
  archive: "De-identifiziertes Archiv (zip)",
  archiveBuild: "De-identifiziertes Archiv erstellen",
  archiveFailed: "das Archiv ist fehlgeschlagen",
  jobSteps: { queued: "in der Warteschlange", "reading the session": "Sitzung wird gelesen", tables: "Tabellen",
              "audit log": "Änderungsprotokoll", done: "fertig", analysing: (id) => `Versuch ${id} wird analysiert`,
              trial: (id) => `Versuch ${id}`, figure: (c) => `Abbildung ${c}` },
  sessionNotes: "Notizen zur Sitzung",
  subjectNotes: "Notizen zur Person",
  saveNotes: "Notizen speichern",
  notesEditedBy: (name, w) => `zuletzt bearbeitet von ${name}, ${w}`,
  notesSaved: "Notizen gespeichert.",

  qCondition: (c, first, second) => `Bedingung ${c}: ${first}, dann ${second}`,
  qBlinded: " (verblindet)",
  qAnsweredBefore: " · schon beantwortet: dies ersetzt es",
  qOptional: " (optional)",
  na: "k. A.",
  notAnswered: "nicht beantwortet",
  saveAnswers: "Antworten speichern",
  qToFix: (n) => `${n} ${plural(n, "Antwort", "Antworten")} zu korrigieren`,
  qRequired: (id, na) => `Frage ${id} braucht eine Antwort${na ? " (oder k. A., wenn sie nicht zutrifft)" : ""}.`,
};

export const CATALOGUES = { en, de };
export const LANGUAGES = Object.keys(CATALOGUES);

/** The active catalogue (filled by `setLanguage`; English until then). */
export const T = { ...en };
let lang = "en";

/** The language of the browser if kneetune has it, else English. */
export function browserLanguage() {
  const want = (navigator.languages && navigator.languages.length ? navigator.languages : [navigator.language || "en"]);
  for (const l of want) {
    const short = String(l).slice(0, 2).toLowerCase();
    if (CATALOGUES[short]) return short;
  }
  return "en";
}

/** Use `code` ("en" or "de"; "" or unknown: the browser's) for every text and number from now on. */
export function setLanguage(code) {
  lang = CATALOGUES[code] ? code : browserLanguage();
  Object.assign(T, CATALOGUES[lang]);
  document.documentElement.lang = lang;
  return lang;
}

export function language() { return lang; }

/** Fill the texts the HTML names: data-t (text), data-ph (placeholder), data-title (tooltip). */
export function translatePage(root = document) {
  for (const el of root.querySelectorAll("[data-t]")) {
    const v = T[el.dataset.t];
    if (typeof v === "string") el.textContent = v;
  }
  for (const el of root.querySelectorAll("[data-ph]")) el.placeholder = T[el.dataset.ph] ?? "";
  for (const el of root.querySelectorAll("[data-title]")) el.title = T[el.dataset.title] ?? "";
}

/** A report or archive job's step, named in English by the server, in the active language (else as sent). */
export function jobStep(what) {
  const steps = T.jobSteps;
  const m = /^(analysing trial|trial|figure) (.+)$/.exec(what);
  if (m) return steps[m[1] === "analysing trial" ? "analysing" : m[1]](m[2]);
  return typeof steps[what] === "string" ? steps[what] : what;
}

const formats = {};
function numberFormat(digits, fixed) {
  const key = `${lang}:${digits}:${fixed}`;
  formats[key] = formats[key] || new Intl.NumberFormat(lang, {
    maximumFractionDigits: digits, minimumFractionDigits: fixed ? digits : 0, useGrouping: false });
  return formats[key];
}

/** A number in the locale's format (decimal comma in German), at most (`fixed`: exactly) `digits` decimals. */
export function num(v, digits = 4, fixed = false) {
  if (v === null || v === undefined || v === "") return "—";
  if (typeof v !== "number") return String(v);
  return numberFormat(digits, fixed).format(v);
}

/** A Unix time (s) as the locale's time of day. */
export function clock(t) { return new Date(t * 1000).toLocaleTimeString(lang); }

/** A Unix time (s) as the locale's date and time. */
export function dateTime(t) { return t ? new Date(t * 1000).toLocaleString(lang) : "–"; }

/** Bytes in the locale's format with a decimal unit (1 GB = 10^9 bytes). */
export function bytes(n) {
  const units = ["B", "kB", "MB", "GB", "TB"];
  let i = 0;
  while (n >= 1000 && i < units.length - 1) { n /= 1000; i++; }
  return `${num(n, i ? 1 : 0)} ${units[i]}`;
}

/**
 * A number as typed: either decimal separator ("0,5" and "0.5" are 0.5 in every language).
 * A separator that reads as the locale's thousands separator ("1,000" in English, "1.000" in
 * German) is refused as ambiguous rather than guessed.
 * @returns {{value: number} | {empty: true} | {error: string}}
 */
export function parseNumber(raw) {
  const s = String(raw).trim().replace(/^\u2212/, "-");
  if (s === "") return { empty: true };
  if (!/^[+-]?(\d+([.,]\d*)?|[.,]\d+)$/.test(s)) return { error: T.notANumber(raw.trim()) };
  const group = lang === "de" ? "." : ",";
  if (new RegExp(`^[+-]?[1-9]\\d{0,2}\\${group}\\d{3}$`).test(s)) return { error: T.ambiguousNumber(raw.trim()) };
  return { value: Number(s.replace(",", ".")) };
}

// Bit values of controller.law.safety.Event (the stream's safety_events) and controller.runtime.ipc.Flag;
// tests/controller/test_web_constants.py keeps them equal to the Python ones.
export const EVENT_BITS = {
  SATURATED: 1, RATE_LIMITED: 2, WALL: 4, KNEE_NONFINITE: 8, KNEE_STALE: 16, IMU_STALE: 32,
  ESTOP: 64, OUTPUT_NONFINITE: 128, ADAPTIVE_LIMITED: 256, REFERENCE_INVALID: 512,
  BOARD_ESTOP: 1024, IMU_NONFINITE: 2048,
};
export const FLAG = { ESTOP: 1, HUMRAC: 2, TRIAL: 4, NEURIMP: 8 };

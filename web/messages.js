// Every text the dashboard shows, defined once.

export const T = {
  appName: "kneetune",
  loginTitle: "Sign in to the tuning dashboard",
  loginButton: "Sign in",
  setupTitle: "Create the first administrator",
  setupHint: "This one-time link was printed by `kneetune serve` on the clinic computer.",
  setupButton: "Create account and sign in",
  setupNeeded: "No account exists yet. Open the one-time setup link printed by `kneetune serve`, "
    + "or create one with `kneetune user add NAME --role admin`.",
  logout: "Sign out",
  readOnly: "Read-only (viewer): you can watch, not change.",

  estop: "E-STOP",
  estopLatched: "E-STOP LATCHED — torque off, passive damping.",
  estopReset: "Reset e-stop",
  estopResetConfirm: "Clear the e-stop? The knee will apply torque again.",

  tare: "Tare IMUs",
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
  modeConfirm: (m) => `Switch the impedance model to ${m}? It takes effect at the next entry into each state.`,

  controllerRunning: "Controller running",
  controllerAbsent: "No controller",
  controllerStopped: (s) => `Controller ${s}`,
  streamLost: "Telemetry interrupted — reconnecting…",
  loop: (hz, p99) => `Loop ${hz ?? "–"} Hz · p99 ${p99 ?? "–"} µs`,
  patient: (falls, fallen) => fallen
    ? `Simulated patient fell — standing up again (${falls} fall${falls === 1 ? "" : "s"})`
    : `Simulated patient · ${falls === 0 ? "no falls" : `${falls} fall${falls === 1 ? "" : "s"}`}`,

  live: "Live gait",
  kneeAngle: "Knee angle",
  reference: "Reference",
  band: "Reference ±5°",
  torques: "Knee torque",
  tauTotal: "Commanded",
  tauImp: "Impedance",
  tauAdapt: "Adaptive (HuMRAC)",
  gaitStates: "Gait state",
  gaitCycle: "Knee angle over the gait cycle",
  normativeBand: (band) => `Normative ±1 SD (Schwartz 2008, ${band})`,
  normativeMean: "Normative mean",
  lastStrides: (n) => `Last ${n} strides`,
  view3dUnavailable: "3D view not available on this server.",
  states: { 1: "1 · early-mid stance", 2: "2 · late stance", 3: "3 · swing flexion", 4: "4 · late swing" },

  tuning: "Gain schedule",
  running: (v) => `Version ${v} runs`,
  parameter: "Parameter",
  edited: (n) => n === 1 ? "1 change not applied" : `${n} changes not applied`,
  noEdits: "No changes — the table shows what runs.",
  review: "Review & apply…",
  discard: "Discard edits",
  resetDefaults: "Table I defaults",
  undo: "Undo last change",
  nothingToUndo: "No applied gain change to undo.",
  applyTitle: "Apply these changes?",
  undoTitle: "Undo the last change?",
  applyHint: "Apply only while the patient stands still or sits. New gains take effect at the next entry into each state.",
  reason: "Reason (kept in the audit log)",
  applyNow: "Apply now",
  cancel: "Cancel",
  applied: (v) => `Applied — version ${v} runs.`,
  refused: "Refused — nothing was applied:",
  stale: "Someone changed the gains meanwhile. The table now shows what runs; your edits are kept where they still differ.",
  allowed: (lo, hi) => `allowed ${lo ?? "–"} … ${hi ?? "–"}`,

  audit: "Change log",
  auditEmpty: "No changes yet.",
  auditApplied: "applied",
  auditNotApplied: "not applied",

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
  },
};

// Bit values of controller.safety.Event (the stream's safety_events) and controller.ipc.Flag.
export const EVENT_BITS = {
  SATURATED: 1, RATE_LIMITED: 2, WALL: 4, KNEE_NONFINITE: 8, KNEE_STALE: 16, IMU_STALE: 32,
  ESTOP: 64, OUTPUT_NONFINITE: 128, ADAPTIVE_LIMITED: 256, REFERENCE_INVALID: 512,
  BOARD_ESTOP: 1024, IMU_NONFINITE: 2048,
};
export const FLAG = { ESTOP: 1, HUMRAC: 2, TRIAL: 4, NEURIMP: 8 };

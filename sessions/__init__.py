"""Clinical data: the session store and everything a tuning session leaves behind.

store        SQLite file, schema migrations (the dashboard's account tables too), audit log
clinic       queries of the clinical tables (subjects, sessions, trials, responses, safety events)
models       frozen rows of those tables
protocol     protocols as data (Table III built in), plans with randomised order, progress
instruments  questionnaires as versioned data (Table V built in), validation of answers
recording    the trial file: append-only CRC'd blocks, torn-tail recovery
recorder     the recorder process (ring reader, fsync every 50 ms)
analysis     strides, stance RMSE (eq. 19, Table IV), gait-cycle curves (Fig. 6), normative band
figures      the Fig. 6 analogue as SVG and PDF vector drawing
report       HTML and PDF session reports
export       CSV, C3D and the de-identified archive
simulate     simulated trials and sessions (the real tick, offline)
bench        kneetune bench report / recorder

Two names share a stem and hold different things: `recording` is a file (one trial's 1 kHz
samples, its format and reader), `recorder` the process that writes those files. `clinic` queries
the clinical rows in SQLite (subjects, sessions, trials, answers) that point to them.
"""

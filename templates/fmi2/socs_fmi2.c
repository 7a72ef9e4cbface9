/*
 * socs_fmi2.c -- FMI 2.0 Model Exchange layer of socs-compiler (model independent).
 *
 * Implements the 35 Model Exchange functions of FMI 2.0 on top of the ABI of a
 * generated model (NAME_rhs, NAME_jac, NAME_coordinates, NAME_outputs), which
 * socs_fmi2_model.h names through SOCS_* macros together with the table of
 * value references.  Nothing here depends on a particular model: an FMI 3.0
 * layer can be written the same way against the same glue header.
 *
 * Value references (SOCS_VR_KINDS / SOCS_VR_INDICES):
 *   SOCS_VR_STATE       y[i]            the continuous states
 *   SOCS_VR_DERIVATIVE  dydt[i]         their derivatives
 *   SOCS_VR_COORDINATE  q[i]            a coordinate that is not a state
 *   SOCS_VR_VELOCITY    qd[i]           a velocity that is not a state
 *   SOCS_VR_OUTPUT      out[i]          the outputs (the Lagrangian's energy first)
 *   SOCS_VR_PARAMETER   p[i]            the parameters (fixed)
 *
 * Supported: everything Model Exchange needs, FMU state get/set/serialize,
 * and directional derivatives (providesDirectionalDerivative="true") of the
 * state derivatives, outputs, coordinates and velocities with respect to the
 * states (NAME_jac, NAME_outputs_jac, NAME_coordinates_jac) and, in
 * Initialization Mode only, the parameters (NAME_jac_p...): FMI 2.0's knowns
 * are the states and inputs in Continuous-Time and Event Mode, the inputs and
 * the variables with initial="exact" (states, parameters) in Initialization Mode.
 * There are no Integer, Boolean or String variables and no event indicators.
 * A nonzero status of the model is reported through the logger; a recoverable
 * one (SOCS_STATUS_RECOVERABLE: a state outside its declared domain, a
 * nonfinite result, ...) returns fmi2Discard, so that the integrator rejects
 * the step and retries a smaller one (FMI 2.0, sec. 2.1.3), a fatal one (a
 * parameter outside its domain) fmi2Error.  At fmi2ExitInitializationMode
 * every status is an error: there is no step to shrink.
 *
 * The Co-Simulation layer socs_fmi2_cs.c includes this file after defining
 * SOCS_FMI2_CS and the hooks SOCS_STATE_EXTRA and SOCS_COMPONENT_EXTRA (its
 * solver's fields); the Model Exchange functions are then left out.
 *
 * Compile with the FMI 2.0 headers (fmi2Functions.h, fmi2FunctionTypes.h,
 * fmi2TypesPlatform.h) on the include path; they are not part of this file.
 */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "socs_fmi2_model.h"

enum { SOCS_VR_STATE, SOCS_VR_DERIVATIVE, SOCS_VR_COORDINATE, SOCS_VR_VELOCITY, SOCS_VR_OUTPUT,
       SOCS_VR_PARAMETER };
enum { MODE_INSTANTIATED, MODE_INITIALIZATION, MODE_EVENT, MODE_CONTINUOUS, MODE_TERMINATED,
       MODE_ERROR };

static const int vr_kind[SOCS_NVR] = SOCS_VR_KINDS;
static const int vr_index[SOCS_NVR] = SOCS_VR_INDICES;
static const double parameter_defaults[SOCS_NP + 1] = SOCS_PARAMETER_START;
static const double state_start[SOCS_NY] = SOCS_STATE_START;
static const char *const status_names[] = SOCS_STATUS_NAMES;
static const int status_recoverable[] = SOCS_STATUS_RECOVERABLE;

#ifdef SOCS_FMI2_CS
#define SOCS_FMI2_TYPE fmi2CoSimulation
#define SOCS_FMI2_TYPE_TEXT "Co-Simulation"
#else
#define SOCS_FMI2_TYPE fmi2ModelExchange
#define SOCS_FMI2_TYPE_TEXT "Model Exchange"
#define SOCS_STATE_EXTRA
#define SOCS_COMPONENT_EXTRA
#endif

typedef struct {
    int mode;
    double t;
    double y[SOCS_NY];
    double p[SOCS_NP + 1];
    SOCS_STATE_EXTRA
} socs_state;

typedef struct {
    char *name;
    fmi2CallbackFunctions cb;
    fmi2Boolean logging;
    socs_state s;
    int valid;                          /* dydt, q, qd, out belong to (t, y, p) */
    double dydt[SOCS_NY];
    double q[SOCS_NQ], qd[SOCS_NQ];
    double out[SOCS_NOUT];
    double J[SOCS_NY * SOCS_NY];
    fmi2Boolean tolerance_defined;      /* from fmi2SetupExperiment */
    double tolerance;
    /* fmi2GetDirectionalDerivative: df/dp, d out/dy and d out/dp, d(q, qd)/dy and /dp
       (one spare element each, so that NP = 0 is valid C) */
    double Jp[SOCS_NY * SOCS_NP + 1];
    double dody[SOCS_NOUT * SOCS_NY], dodp[SOCS_NOUT * SOCS_NP + 1];
    double dcdy[2 * SOCS_NQ * SOCS_NY], dcdp[2 * SOCS_NQ * SOCS_NP + 1];
    SOCS_COMPONENT_EXTRA
} socs_component;

/* ---------------------------------------------------------------- logging */
static void socs_log(socs_component *c, fmi2Status status, const char *category,
                     const char *fmt, ...)
{
    char buf[512];
    va_list ap;
    size_t k;
    if (c == NULL || c->cb.logger == NULL || (status == fmi2OK && !c->logging))
        return;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    for (k = 0; buf[k]; k++)            /* the logger may treat the message as a format */
        if (buf[k] == '%')
            buf[k] = '#';
    c->cb.logger(c->cb.componentEnvironment, c->name, status, category, buf);
}

static fmi2Status socs_error(socs_component *c, const char *fn, const char *what)
{
    socs_log(c, fmi2Error, "logStatusError", "%s: %s", fn, what);
    return fmi2Error;
}

static const char *socs_status_name(int status)
{
    int n = (int)(sizeof status_names / sizeof status_names[0]) - 1;
    return (status >= 0 && status < n) ? status_names[status] : "unknown status";
}

/* fmi2Discard for a status that comes from the state (a smaller step may avoid it),
   fmi2Error for the others (an unknown code is fatal) */
static fmi2Status socs_fmi2_status(int status)
{
    int n = (int)(sizeof status_recoverable / sizeof status_recoverable[0]) - 1;
    if (status == 0)
        return fmi2OK;
    return (status > 0 && status < n && status_recoverable[status]) ? fmi2Discard : fmi2Error;
}

#define SOCS_CHECK(c, fn)                                                          \
    do {                                                                           \
        if ((c) == NULL)                                                           \
            return fmi2Error;                                                      \
        if ((c)->s.mode == MODE_ERROR)                                             \
            return socs_error((c), (fn), "the instance is in the error state");    \
    } while (0)

/* ------------------------------------------------------------- evaluation */
/* dydt, q, qd and out at (t, y, p); recoverable: whether a recoverable status may
   be reported as fmi2Discard (else it is an error, as at the initial state) */
static fmi2Status socs_compute(socs_component *c, const char *fn, int recoverable)
{
    fmi2Status status;
    int st;
    const char *which = SOCS_NAME "_rhs";
    if (c->valid)
        return fmi2OK;
    st = SOCS_RHS(c->s.t, c->s.y, c->s.p, c->dydt);
    if (st == 0) {
        which = SOCS_NAME "_coordinates";
        st = SOCS_COORDINATES(c->s.t, c->s.y, c->s.p, c->q, c->qd);
    }
    if (st == 0) {
        which = SOCS_NAME "_outputs";
        st = SOCS_OUTPUTS(c->s.t, c->s.y, c->s.p, c->out);
    }
    if (st != 0) {
        status = socs_fmi2_status(st);
        if (status == fmi2Discard && !recoverable)
            status = fmi2Error;
        socs_log(c, status, status == fmi2Discard ? "logStatusDiscard" : "logStatusError",
                 "%s: %s returned %s at t = %.17g", fn, which, socs_status_name(st), c->s.t);
        return status;
    }
    c->valid = 1;
    return fmi2OK;
}

static void socs_reset(socs_component *c)
{
    memset(&c->s, 0, sizeof c->s);
    c->s.mode = MODE_INSTANTIATED;
    c->s.t = 0.0;
    memcpy(c->s.y, state_start, sizeof c->s.y);
    memcpy(c->s.p, parameter_defaults, sizeof c->s.p);
    c->tolerance_defined = fmi2False;
    c->tolerance = 0.0;
    c->valid = 0;
}

/* ------------------------------------------------------- common functions */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    socs_component *c = (socs_component *)comp;
    (void)nCategories;
    (void)categories;
    if (c == NULL)
        return fmi2Error;
    c->logging = loggingOn;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn)
{
    socs_component *c;
    size_t n;
    (void)fmuResourceLocation;
    (void)visible;
    if (functions == NULL || functions->allocateMemory == NULL || functions->freeMemory == NULL)
        return NULL;
    c = (socs_component *)functions->allocateMemory(1, sizeof(socs_component));
    if (c == NULL)
        return NULL;
    c->cb = *functions;
    c->logging = loggingOn;
    if (instanceName == NULL)
        instanceName = "";
    n = strlen(instanceName) + 1;
    c->name = (char *)functions->allocateMemory(n, 1);
    if (c->name == NULL) {
        functions->freeMemory(c);
        return NULL;
    }
    memcpy(c->name, instanceName, n);
    socs_reset(c);
    if (fmuType != SOCS_FMI2_TYPE) {
        socs_error(c, "fmi2Instantiate", "this FMU supports " SOCS_FMI2_TYPE_TEXT " only");
        functions->freeMemory(c->name);
        functions->freeMemory(c);
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, SOCS_GUID) != 0) {
        socs_error(c, "fmi2Instantiate", "the GUID does not match modelDescription.xml "
                   SOCS_GUID);
        functions->freeMemory(c->name);
        functions->freeMemory(c);
        return NULL;
    }
    return c;
}

void fmi2FreeInstance(fmi2Component comp)
{
    socs_component *c = (socs_component *)comp;
    fmi2CallbackFreeMemory release;
    if (c == NULL)
        return;
    release = c->cb.freeMemory;
    release(c->name);
    release(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime, fmi2Boolean stopTimeDefined,
                               fmi2Real stopTime)
{
    socs_component *c = (socs_component *)comp;
    (void)stopTimeDefined;
    (void)stopTime;
    SOCS_CHECK(c, "fmi2SetupExperiment");
    if (c->s.mode != MODE_INSTANTIATED)
        return socs_error(c, "fmi2SetupExperiment", "only allowed after fmi2Instantiate");
    c->s.t = startTime;
    c->tolerance_defined = toleranceDefined;
    c->tolerance = tolerance;
    c->valid = 0;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component comp)
{
    socs_component *c = (socs_component *)comp;
    SOCS_CHECK(c, "fmi2EnterInitializationMode");
    if (c->s.mode != MODE_INSTANTIATED)
        return socs_error(c, "fmi2EnterInitializationMode", "only allowed after fmi2Instantiate");
    c->s.mode = MODE_INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component comp)
{
    socs_component *c = (socs_component *)comp;
    SOCS_CHECK(c, "fmi2ExitInitializationMode");
    if (c->s.mode != MODE_INITIALIZATION)
        return socs_error(c, "fmi2ExitInitializationMode", "not in initialization mode");
    if (socs_compute(c, "fmi2ExitInitializationMode", 0) != fmi2OK)
        return fmi2Error;
    c->s.mode = MODE_EVENT;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component comp)
{
    socs_component *c = (socs_component *)comp;
    if (c == NULL)
        return fmi2Error;
    c->s.mode = MODE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component comp)
{
    socs_component *c = (socs_component *)comp;
    if (c == NULL)
        return fmi2Error;
    socs_reset(c);
    return fmi2OK;
}

/* ----------------------------------------------------- variables: Real */
fmi2Status fmi2GetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[])
{
    socs_component *c = (socs_component *)comp;
    size_t k;
    SOCS_CHECK(c, "fmi2GetReal");
    if (nvr > 0 && (vr == NULL || value == NULL))
        return socs_error(c, "fmi2GetReal", "null argument");
    for (k = 0; k < nvr; k++) {
        int kind, i;
        if (vr[k] >= SOCS_NVR)
            return socs_error(c, "fmi2GetReal", "unknown value reference");
        kind = vr_kind[vr[k]];
        i = vr_index[vr[k]];
        if (kind == SOCS_VR_STATE) {
            value[k] = c->s.y[i];
        } else if (kind == SOCS_VR_PARAMETER) {
            value[k] = c->s.p[i];
        } else {
            fmi2Status status = socs_compute(c, "fmi2GetReal", 1);
            if (status != fmi2OK)
                return status;
            value[k] = kind == SOCS_VR_DERIVATIVE ? c->dydt[i]
                     : kind == SOCS_VR_COORDINATE ? c->q[i]
                     : kind == SOCS_VR_VELOCITY ? c->qd[i] : c->out[i];
        }
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[])
{
    socs_component *c = (socs_component *)comp;
    size_t k;
    SOCS_CHECK(c, "fmi2SetReal");
    if (nvr > 0 && (vr == NULL || value == NULL))
        return socs_error(c, "fmi2SetReal", "null argument");
    for (k = 0; k < nvr; k++) {
        int kind;
        if (vr[k] >= SOCS_NVR)
            return socs_error(c, "fmi2SetReal", "unknown value reference");
        kind = vr_kind[vr[k]];
        if (kind == SOCS_VR_STATE) {
            if (c->s.mode == MODE_TERMINATED)
                return socs_error(c, "fmi2SetReal", "the instance is terminated");
            c->s.y[vr_index[vr[k]]] = value[k];
        } else if (kind == SOCS_VR_PARAMETER) {
            if (c->s.mode != MODE_INSTANTIATED && c->s.mode != MODE_INITIALIZATION)
                return socs_error(c, "fmi2SetReal", "parameters are fixed after initialization");
            c->s.p[vr_index[vr[k]]] = value[k];
        } else {
            return socs_error(c, "fmi2SetReal", "a calculated variable cannot be set");
        }
        c->valid = 0;
    }
    return fmi2OK;
}

/* ------------------------------------ variables: no Integer, Boolean, String */
#define SOCS_NO_VARIABLES(fn, type, qualifier)                                       \
    fmi2Status fn(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,     \
                  qualifier type value[])                                            \
    {                                                                                \
        socs_component *c = (socs_component *)comp;                                  \
        (void)vr;                                                                    \
        (void)value;                                                                 \
        SOCS_CHECK(c, #fn);                                                          \
        return nvr == 0 ? fmi2OK : socs_error(c, #fn, "the model has no such variables"); \
    }

SOCS_NO_VARIABLES(fmi2GetInteger, fmi2Integer, )
SOCS_NO_VARIABLES(fmi2GetBoolean, fmi2Boolean, )
SOCS_NO_VARIABLES(fmi2GetString, fmi2String, )
SOCS_NO_VARIABLES(fmi2SetInteger, fmi2Integer, const)
SOCS_NO_VARIABLES(fmi2SetBoolean, fmi2Boolean, const)
SOCS_NO_VARIABLES(fmi2SetString, fmi2String, const)

/* ------------------------------------------------------------ FMU state */
fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate)
{
    socs_component *c = (socs_component *)comp;
    socs_state *s;
    SOCS_CHECK(c, "fmi2GetFMUstate");
    if (FMUstate == NULL)
        return socs_error(c, "fmi2GetFMUstate", "null argument");
    s = (socs_state *)*FMUstate;
    if (s == NULL) {
        s = (socs_state *)c->cb.allocateMemory(1, sizeof(socs_state));
        if (s == NULL)
            return socs_error(c, "fmi2GetFMUstate", "out of memory");
    }
    *s = c->s;
    *FMUstate = s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate FMUstate)
{
    socs_component *c = (socs_component *)comp;
    SOCS_CHECK(c, "fmi2SetFMUstate");
    if (FMUstate == NULL)
        return socs_error(c, "fmi2SetFMUstate", "null argument");
    c->s = *(const socs_state *)FMUstate;
    c->valid = 0;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate)
{
    socs_component *c = (socs_component *)comp;
    if (c == NULL)
        return fmi2Error;
    if (FMUstate != NULL && *FMUstate != NULL) {
        c->cb.freeMemory(*FMUstate);
        *FMUstate = NULL;
    }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate FMUstate, size_t *size)
{
    socs_component *c = (socs_component *)comp;
    (void)FMUstate;
    SOCS_CHECK(c, "fmi2SerializedFMUstateSize");
    if (size == NULL)
        return socs_error(c, "fmi2SerializedFMUstateSize", "null argument");
    *size = sizeof(socs_state);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate FMUstate,
                                 fmi2Byte serializedState[], size_t size)
{
    socs_component *c = (socs_component *)comp;
    SOCS_CHECK(c, "fmi2SerializeFMUstate");
    if (FMUstate == NULL || serializedState == NULL || size < sizeof(socs_state))
        return socs_error(c, "fmi2SerializeFMUstate", "null argument or buffer too small");
    memcpy(serializedState, FMUstate, sizeof(socs_state));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp, const fmi2Byte serializedState[],
                                   size_t size, fmi2FMUstate *FMUstate)
{
    socs_component *c = (socs_component *)comp;
    socs_state *s;
    SOCS_CHECK(c, "fmi2DeSerializeFMUstate");
    if (serializedState == NULL || FMUstate == NULL || size != sizeof(socs_state))
        return socs_error(c, "fmi2DeSerializeFMUstate", "null argument or wrong size");
    s = (socs_state *)*FMUstate;
    if (s == NULL) {
        s = (socs_state *)c->cb.allocateMemory(1, sizeof(socs_state));
        if (s == NULL)
            return socs_error(c, "fmi2DeSerializeFMUstate", "out of memory");
    }
    memcpy(s, serializedState, sizeof(socs_state));
    *FMUstate = s;
    return fmi2OK;
}

/* --------------------------------------------------- directional derivative */
/* which of the model's Jacobians the unknowns of a call need */
enum { SOCS_NEED_F = 1, SOCS_NEED_OUT = 2, SOCS_NEED_COORD = 4 };

static int socs_need(int kind)
{
    return kind == SOCS_VR_DERIVATIVE ? SOCS_NEED_F : kind == SOCS_VR_OUTPUT ? SOCS_NEED_OUT
         : kind == SOCS_VR_COORDINATE || kind == SOCS_VR_VELOCITY ? SOCS_NEED_COORD : 0;
}

/* d unknown / d known from the Jacobians computed for the call; par: the known is p[j] */
static double socs_partial(const socs_component *c, int kind, int i, int par, int j)
{
    switch (kind) {
    case SOCS_VR_DERIVATIVE:
        return par ? c->Jp[i * SOCS_NP + j] : c->J[i * SOCS_NY + j];
    case SOCS_VR_OUTPUT:
        return par ? c->dodp[i * SOCS_NP + j] : c->dody[i * SOCS_NY + j];
    case SOCS_VR_VELOCITY:
        i += SOCS_NQ;       /* rows q, then qd */
        /* fall through */
    case SOCS_VR_COORDINATE:
        return par ? c->dcdp[i * SOCS_NP + j] : c->dcdy[i * SOCS_NY + j];
    default:                /* a state that is an output: dy_i/dy_j */
        return !par && i == j ? 1.0 : 0.0;
    }
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component comp, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[])
{
    static const char *const fn = "fmi2GetDirectionalDerivative";
    socs_component *c = (socs_component *)comp;
    size_t u, k;
    int need = 0, params = 0, st = 0;
    const char *which = "";
    SOCS_CHECK(c, fn);
    if ((nUnknown > 0 && (vUnknown_ref == NULL || dvUnknown == NULL))
        || (nKnown > 0 && (vKnown_ref == NULL || dvKnown == NULL)))
        return socs_error(c, fn, "null argument");
    for (u = 0; u < nUnknown; u++) {
        if (vUnknown_ref[u] >= SOCS_NVR || vr_kind[vUnknown_ref[u]] == SOCS_VR_PARAMETER)
            return socs_error(c, fn, "an unknown must be a state derivative, an output "
                              "(a coordinate, a spec output) or a velocity");
        need |= socs_need(vr_kind[vUnknown_ref[u]]);
    }
    for (k = 0; k < nKnown; k++) {
        int kind;
        if (vKnown_ref[k] >= SOCS_NVR)
            return socs_error(c, fn, "unknown value reference");
        kind = vr_kind[vKnown_ref[k]];
        if (kind == SOCS_VR_PARAMETER) {
            if (c->s.mode != MODE_INITIALIZATION)
                return socs_error(c, fn, "parameters are knowns in Initialization Mode only "
                                  "(FMI 2.0: the knowns of Continuous-Time and Event Mode "
                                  "are the states and inputs)");
            params = 1;
        } else if (kind != SOCS_VR_STATE) {
            return socs_error(c, fn, "a known must be a state (or, in Initialization Mode, "
                              "a parameter)");
        }
    }
    if (need & SOCS_NEED_F) {
        which = SOCS_NAME "_jac";
        st = SOCS_JAC(c->s.t, c->s.y, c->s.p, c->J);
        if (st == 0 && params) {
            which = SOCS_NAME "_jac_p";
            st = SOCS_JAC_P(c->s.t, c->s.y, c->s.p, c->Jp);
        }
    }
    if (st == 0 && (need & SOCS_NEED_OUT)) {
        which = SOCS_NAME "_outputs_jac";
        st = SOCS_OUTPUTS_JAC(c->s.t, c->s.y, c->s.p, c->dody, c->dodp);
    }
    if (st == 0 && (need & SOCS_NEED_COORD)) {
        which = SOCS_NAME "_coordinates_jac";
        st = SOCS_COORDINATES_JAC(c->s.t, c->s.y, c->s.p, c->dcdy, c->dcdp);
    }
    if (st != 0) {
        socs_log(c, fmi2Error, "logStatusError", "%s: %s returned %s at t = %.17g", fn, which,
                 socs_status_name(st), c->s.t);
        return fmi2Error;
    }
    for (u = 0; u < nUnknown; u++) {
        const int kind = vr_kind[vUnknown_ref[u]], i = vr_index[vUnknown_ref[u]];
        double acc = 0.0;
        for (k = 0; k < nKnown; k++)
            acc += socs_partial(c, kind, i, vr_kind[vKnown_ref[k]] == SOCS_VR_PARAMETER,
                                vr_index[vKnown_ref[k]]) * dvKnown[k];
        dvUnknown[u] = acc;
    }
    return fmi2OK;
}

/* ------------------------------------------------ Model Exchange functions */
#ifndef SOCS_FMI2_CS
fmi2Status fmi2EnterEventMode(fmi2Component comp)
{
    socs_component *c = (socs_component *)comp;
    SOCS_CHECK(c, "fmi2EnterEventMode");
    c->s.mode = MODE_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component comp, fmi2EventInfo *eventInfo)
{
    socs_component *c = (socs_component *)comp;
    SOCS_CHECK(c, "fmi2NewDiscreteStates");
    if (eventInfo == NULL)
        return socs_error(c, "fmi2NewDiscreteStates", "null argument");
    eventInfo->newDiscreteStatesNeeded = fmi2False;
    eventInfo->terminateSimulation = fmi2False;
    eventInfo->nominalsOfContinuousStatesChanged = fmi2False;
    eventInfo->valuesOfContinuousStatesChanged = fmi2False;
    eventInfo->nextEventTimeDefined = fmi2False;
    eventInfo->nextEventTime = 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component comp)
{
    socs_component *c = (socs_component *)comp;
    SOCS_CHECK(c, "fmi2EnterContinuousTimeMode");
    c->s.mode = MODE_CONTINUOUS;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component comp,
                                       fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation)
{
    socs_component *c = (socs_component *)comp;
    (void)noSetFMUStatePriorToCurrentPoint;
    SOCS_CHECK(c, "fmi2CompletedIntegratorStep");
    if (enterEventMode != NULL)
        *enterEventMode = fmi2False;
    if (terminateSimulation != NULL)
        *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component comp, fmi2Real time)
{
    socs_component *c = (socs_component *)comp;
    SOCS_CHECK(c, "fmi2SetTime");
    c->s.t = time;
    c->valid = 0;
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component comp, const fmi2Real x[], size_t nx)
{
    socs_component *c = (socs_component *)comp;
    SOCS_CHECK(c, "fmi2SetContinuousStates");
    if (nx != SOCS_NY || x == NULL)
        return socs_error(c, "fmi2SetContinuousStates", "wrong number of states");
    memcpy(c->s.y, x, sizeof c->s.y);
    c->valid = 0;
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component comp, fmi2Real derivatives[], size_t nx)
{
    socs_component *c = (socs_component *)comp;
    fmi2Status status;
    SOCS_CHECK(c, "fmi2GetDerivatives");
    if (nx != SOCS_NY || derivatives == NULL)
        return socs_error(c, "fmi2GetDerivatives", "wrong number of states");
    status = socs_compute(c, "fmi2GetDerivatives", 1);
    if (status != fmi2OK)
        return status;
    memcpy(derivatives, c->dydt, sizeof c->dydt);
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component comp, fmi2Real eventIndicators[], size_t ni)
{
    socs_component *c = (socs_component *)comp;
    (void)eventIndicators;
    SOCS_CHECK(c, "fmi2GetEventIndicators");
    return ni == 0 ? fmi2OK : socs_error(c, "fmi2GetEventIndicators", "the model has none");
}

fmi2Status fmi2GetContinuousStates(fmi2Component comp, fmi2Real x[], size_t nx)
{
    socs_component *c = (socs_component *)comp;
    SOCS_CHECK(c, "fmi2GetContinuousStates");
    if (nx != SOCS_NY || x == NULL)
        return socs_error(c, "fmi2GetContinuousStates", "wrong number of states");
    memcpy(x, c->s.y, sizeof c->s.y);
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component comp, fmi2Real x_nominal[], size_t nx)
{
    socs_component *c = (socs_component *)comp;
    size_t i;
    SOCS_CHECK(c, "fmi2GetNominalsOfContinuousStates");
    if (nx != SOCS_NY || x_nominal == NULL)
        return socs_error(c, "fmi2GetNominalsOfContinuousStates", "wrong number of states");
    for (i = 0; i < nx; i++)
        x_nominal[i] = 1.0;
    return fmi2OK;
}
#endif /* SOCS_FMI2_CS */

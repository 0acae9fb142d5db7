/*
 * The FMU state (fmi2GetFMUstate ... fmi3DeserializeFMUState): whether the instance was
 * initialized, the parameters the host set, the filter's estimate, its sample counter and
 * the outputs shown, copied, restored and serialized. A plant without events holds nothing
 * between samples (the core sets its time and states before every call); a plant with
 * events or discrete state holds the reference FMU state every batch member starts from
 * (plant.h), which the estimator's state carries as a copy made by the plant's own
 * Get/SetFMUstate, and serializes by the plant's serialization functions, where the plant
 * declares canSerializeFMUstate (else serializing fails, saying so). A state of an
 * initialized instance set into one that is not (just instantiated, as a resume from a
 * saved state does) initializes its plant first; a state of one not initialized set into
 * one that is resets its plant.
 */
#include "fmu_state.h"
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "config.h"
#include "messages.h"

/* nx, nu, ny: the instance's dimensions, which a state set into it must have; plant: a copy
 * of the plant's reference FMU state (NULL: none, the plant has no events or was not yet
 * initialized) */
typedef struct {
    int nx, nu, ny, initialized;
    long j;
    double t0, tbuf[2], t_comm, *U, *mean, *PL, *par, *par_set, *out;
    void *plant;
} Saved;

/* the outputs: x, sd (nx each), y, sd y (ny each), nis, updated, xp (nx); then the gate's
 * recovery rule: each output's rejections in a row and whether it is taken ungated (ny each) */
static size_t out_len(const Est *e) {
    return 3 * (size_t)e->cfg.nx + 4 * (size_t)e->cfg.ny + 2;
}

static size_t gate_at(const Est *e) { return 3 * (size_t)e->cfg.nx + 2 * (size_t)e->cfg.ny + 2; }

/* the parameters init, Q, P0 (nx each), R (ny) */
static size_t par_len(const Est *e) { return 3 * (size_t)e->cfg.nx + e->cfg.ny; }

static void save_to(const Est *e, Saved *s) {
    size_t n = e->cfg.nx;
    s->j = e->j; s->t0 = e->t0; s->tbuf[0] = e->tbuf[0]; s->tbuf[1] = e->tbuf[1];
    s->t_comm = e->t_comm;
    s->initialized = e->initialized;
    for (size_t i = 0; i < par_len(e); i++) {
        s->par[i] = e->par[i];
        s->par_set[i] = e->par_set[i];
    }
    memcpy(s->U, e->U, sizeof(double) * 2 * e->cfg.nu);
    memcpy(s->mean, e->mean, sizeof(double) * n);
    memcpy(s->PL, e->PL, sizeof(double) * n * n);
    memcpy(s->out, e->x_out, sizeof(double) * n);
    memcpy(s->out + n, e->sd_out, sizeof(double) * n);
    memcpy(s->out + 2 * n, e->y_out, sizeof(double) * e->cfg.ny);
    memcpy(s->out + 2 * n + e->cfg.ny, e->sdy_out, sizeof(double) * e->cfg.ny);
    s->out[2 * n + 2 * e->cfg.ny] = e->nis_out;
    s->out[2 * n + 2 * e->cfg.ny + 1] = e->upd_out;
    memcpy(s->out + 2 * n + 2 * e->cfg.ny + 2, e->xp_out, sizeof(double) * n);
    for (int i = 0; i < e->cfg.ny; i++) {
        s->out[gate_at(e) + i] = e->gate_run[i];
        s->out[gate_at(e) + e->cfg.ny + i] = e->gate_off[i];
    }
}

static void state_free(Est *e, Saved *s) {
    if (s) {
        est_plant_free_state(&e->plant, &s->plant);
        free(s->U); free(s->mean); free(s->PL); free(s->par); free(s->par_set); free(s->out);
        free(s);
    }
}

/* 1 (logged) when the state s was not made by an instance of this FMU's dimensions */
static int foreign_state(Est *e, const Saved *s, const char *call) {
    if (s->nx == e->cfg.nx && s->nu == e->cfg.nu && s->ny == e->cfg.ny) return 0;
    est_log(&e->log, EST_ERROR, "%s: the FMU state is of an estimator with %d states, %d inputs "
            "and %d outputs, this one has %d, %d, %d", call, s->nx, s->nu, s->ny, e->cfg.nx,
            e->cfg.nu, e->cfg.ny);
    return 1;
}

/* The current state into *state (a new one when *state is NULL). */
int est_state_get(Est *e, void **state) {
    Saved *s = *state;
    if (s && foreign_state(e, s, "getting the FMU state")) return EST_ERROR;
    if (!s) {
        s = calloc(1, sizeof(Saved));
        if (!s) { est_log(&e->log, EST_ERROR, "out of memory"); return EST_ERROR; }
        s->nx = e->cfg.nx; s->nu = e->cfg.nu; s->ny = e->cfg.ny;
        s->U = calloc(2 * (size_t)e->cfg.nu + 1, sizeof(double));
        s->mean = calloc(e->cfg.nx, sizeof(double));
        s->PL = calloc((size_t)e->cfg.nx * e->cfg.nx, sizeof(double));
        s->out = calloc(out_len(e), sizeof(double));
        s->par = calloc(par_len(e), sizeof(double));
        s->par_set = calloc(par_len(e), sizeof(double));
        if (!s->U || !s->mean || !s->PL || !s->out || !s->par || !s->par_set) {
            state_free(e, s);
            est_log(&e->log, EST_ERROR, "out of memory");
            return EST_ERROR;
        }
    }
    if (e->initialized && e->plant.reference) {   /* a copy of the plant's reference state */
        if (est_plant_copy_state(&e->plant, &e->log, e->plant.reference, &s->plant,
                                 "getting the FMU state")) {
            if (!*state) state_free(e, s);
            return EST_ERROR;
        }
    } else {
        est_plant_free_state(&e->plant, &s->plant);
    }
    save_to(e, s);
    *state = s;
    return EST_OK;
}

int est_state_set(Est *e, const void *state) {
    const Saved *s = state;
    size_t n = e->cfg.nx;
    if (!s) { est_log(&e->log, EST_ERROR, "no FMU state to set"); return EST_ERROR; }
    if (foreign_state(e, s, "setting the FMU state")) return EST_ERROR;
    if (s->initialized && !e->initialized && !e->plant.live
        && est_enter_init(e, s->t0) != EST_OK) {   /* the plant initialized at the state's start */
        est_log(&e->log, EST_ERROR, "setting the FMU state: initializing the plant failed");
        return EST_ERROR;
    }
    if (!s->initialized && e->initialized && est_plant_reset(&e->plant)) {
        est_log(&e->log, EST_ERROR, "setting the FMU state of an instance not initialized: "
                "the plant's %s failed", e->plant.fmi3 ? "fmi3Reset" : "fmi2Reset");
        return EST_ERROR;
    }
    if (s->initialized && e->plant.events) {   /* the plant's reference state as saved */
        if (!s->plant) {
            est_log(&e->log, EST_ERROR, "setting the FMU state: it holds no reference FMU state "
                    "of the plant, which its events need");
            return EST_ERROR;
        }
        if (est_plant_copy_state(&e->plant, &e->log, s->plant, &e->plant.reference,
                                 "setting the FMU state"))
            return EST_ERROR;
        /* the plant now holds the parameter values of the saved reference state: written
         * again before the next use (each member is restored and given its own anyway) */
        for (int j = 0; j < e->m.np; j++) e->m.p_force[j] = NAN;
    }
    for (size_t i = 0; i < par_len(e); i++) {
        e->par[i] = s->par[i];
        e->par_set[i] = s->par_set[i] != 0.0;
    }
    /* the parameters were valid where the state's instance was initialized */
    if (s->initialized && est_apply_parameters(e)) return EST_ERROR;
    e->initialized = s->initialized;
    e->j = s->j; e->t0 = s->t0; e->tbuf[0] = s->tbuf[0]; e->tbuf[1] = s->tbuf[1];
    e->t_comm = s->t_comm;
    memcpy(e->U, s->U, sizeof(double) * 2 * e->cfg.nu);
    memcpy(e->mean, s->mean, sizeof(double) * n);
    memcpy(e->PL, s->PL, sizeof(double) * n * n);
    memcpy(e->x_out, s->out, sizeof(double) * n);
    memcpy(e->sd_out, s->out + n, sizeof(double) * n);
    memcpy(e->y_out, s->out + 2 * n, sizeof(double) * e->cfg.ny);
    memcpy(e->sdy_out, s->out + 2 * n + e->cfg.ny, sizeof(double) * e->cfg.ny);
    e->nis_out = s->out[2 * n + 2 * e->cfg.ny];
    e->upd_out = s->out[2 * n + 2 * e->cfg.ny + 1];
    memcpy(e->xp_out, s->out + 2 * n + 2 * e->cfg.ny + 2, sizeof(double) * n);
    for (int i = 0; i < e->cfg.ny; i++) {
        e->gate_run[i] = (int)s->out[gate_at(e) + i];
        e->gate_off[i] = s->out[gate_at(e) + e->cfg.ny + i] != 0.0;
    }
    e->xp_stale = s->initialized && s->j > 0;   /* predicted again when read: the same numbers */
    return EST_OK;
}

void est_state_free(Est *e, void **state) {
    if (state) { state_free(e, *state); *state = NULL; }
}

/* Serialized, as doubles: a header (STATE_MAGIC, STATE_VERSION, nx, nu, ny), then j, t0,
 * tbuf[2], t_comm, initialized (0 or 1), U (2 nu), mean (nx), PL (nx^2), the parameters
 * (3 nx + ny) and which were set (0 or 1 each), the outputs; with a plant with events, then
 * the byte count of the plant's serialized reference state (0: none) and those bytes, as
 * the plant's SerializeFMUstate writes them. */
#define STATE_MAGIC 1179473227.0   /* "FMUK" */
#define STATE_VERSION 3.0
#define STATE_HEADER 5
#define STATE_SCALARS 6

/* the bytes before the plant's part */
static size_t own_size(const Est *e) {
    return sizeof(double) * (STATE_HEADER + STATE_SCALARS + 2 * (size_t)e->cfg.nu + e->cfg.nx
                             + (size_t)e->cfg.nx * e->cfg.nx + 2 * par_len(e) + out_len(e)
                             + (e->plant.events ? 1 : 0));
}

int est_state_size(Est *e, const void *state, size_t *size, const char *call) {
    const Saved *s = state;
    size_t plant = 0;
    if (!s) { est_log(&e->log, EST_ERROR, "%s: no FMU state", call); return EST_ERROR; }
    if (foreign_state(e, s, call)) return EST_ERROR;
    if (s->plant && est_plant_state_size(&e->plant, &e->log, s->plant, &plant, call))
        return EST_ERROR;
    *size = own_size(e) + plant;
    return EST_OK;
}

int est_serialize(Est *e, const void *state, unsigned char data[], size_t size) {
    const char *call = "serializing the FMU state";
    const Saved *s = state;
    const size_t own = own_size(e);
    size_t need, plant;
    double *p, *d;
    if (est_state_size(e, state, &need, call) != EST_OK) return EST_ERROR;
    plant = need - own;
    if (!data || size < need) {
        est_log(&e->log, EST_ERROR, "serializing the FMU state needs %zu bytes, got %zu", need,
                size);
        return EST_ERROR;
    }
    p = malloc(own);
    if (!p) { est_log(&e->log, EST_ERROR, "out of memory"); return EST_ERROR; }
    p[0] = STATE_MAGIC; p[1] = STATE_VERSION; p[2] = e->cfg.nx; p[3] = e->cfg.nu; p[4] = e->cfg.ny;
    d = p + STATE_HEADER;
    d[0] = (double)s->j; d[1] = s->t0; d[2] = s->tbuf[0]; d[3] = s->tbuf[1]; d[4] = s->t_comm;
    d[5] = s->initialized ? 1.0 : 0.0;
    d += STATE_SCALARS;
    memcpy(d, s->U, sizeof(double) * 2 * e->cfg.nu); d += 2 * e->cfg.nu;
    memcpy(d, s->mean, sizeof(double) * e->cfg.nx); d += e->cfg.nx;
    memcpy(d, s->PL, sizeof(double) * e->cfg.nx * e->cfg.nx); d += (size_t)e->cfg.nx * e->cfg.nx;
    memcpy(d, s->par, sizeof(double) * par_len(e)); d += par_len(e);
    memcpy(d, s->par_set, sizeof(double) * par_len(e)); d += par_len(e);
    memcpy(d, s->out, sizeof(double) * out_len(e)); d += out_len(e);
    if (e->plant.events) d[0] = (double)plant;
    memcpy(data, p, own);
    free(p);
    if (plant && est_plant_serialize(&e->plant, &e->log, s->plant, data + own, plant, call))
        return EST_ERROR;
    return EST_OK;
}

/* A serialized state of exactly this estimator's size, header and dimensions, with a sample
 * counter that is a whole number >= 0 (and with a plant with events, the plant's part of
 * the size it says, there where the state is of an initialized instance); else logged and
 * refused. */
int est_deserialize(Est *e, const unsigned char data[], size_t size, void **state) {
    const char *call = "deserializing the FMU state";
    const size_t own = own_size(e);
    size_t need = own, plant = 0;
    double *p, *d;
    Saved *s;
    if (data && e->plant.events && size >= own) {   /* the plant's part, as the bytes say */
        double count;
        memcpy(&count, data + own - sizeof(double), sizeof(double));
        if (est_whole_in(count, 0.0, 9007199254740992.0)) plant = (size_t)count;
        need = own + plant;
    }
    if (!data || size != need) {
        est_log(&e->log, EST_ERROR, "a serialized FMU state of this estimator has %zu bytes, got "
                "%zu", need, size);
        return EST_ERROR;
    }
    p = malloc(own);
    if (!p) { est_log(&e->log, EST_ERROR, "out of memory"); return EST_ERROR; }
    memcpy(p, data, own);
    if (p[0] != STATE_MAGIC || p[1] != STATE_VERSION || p[2] != e->cfg.nx || p[3] != e->cfg.nu
        || p[4] != e->cfg.ny
        || !est_whole_in(p[STATE_HEADER], 0.0,
                         sizeof(long) >= 8 ? 9007199254740992.0 : 2147483647.0)
        || !(p[STATE_HEADER + 5] == 0.0 || p[STATE_HEADER + 5] == 1.0)) {
        est_log(&e->log, EST_ERROR, "the serialized FMU state is not one of this estimator "
                "(version %g, %g states, %g inputs, %g outputs, expected version %g with %d, %d, "
                "%d)", p[1], p[2], p[3], p[4], STATE_VERSION, e->cfg.nx, e->cfg.nu, e->cfg.ny);
        free(p);
        return EST_ERROR;
    }
    if (e->plant.events && (p[STATE_HEADER + 5] == 1.0) != (plant > 0)) {
        est_log(&e->log, EST_ERROR, "the serialized FMU state is not one of this estimator: "
                "%s", plant ? "a state before initialization holds a reference state of the "
                "plant" : "the state of an initialized instance holds no reference state of "
                "the plant, which its events need");
        free(p);
        return EST_ERROR;
    }
    *state = NULL;
    if (est_state_get(e, state) != EST_OK) { free(p); return EST_ERROR; }
    s = *state;
    est_plant_free_state(&e->plant, &s->plant);
    if (plant && est_plant_deserialize(&e->plant, &e->log, data + own, plant, &s->plant, call)) {
        state_free(e, s);
        *state = NULL;
        free(p);
        return EST_ERROR;
    }
    d = p + STATE_HEADER;
    s->j = (long)d[0]; s->t0 = d[1]; s->tbuf[0] = d[2]; s->tbuf[1] = d[3]; s->t_comm = d[4];
    s->initialized = d[5] != 0.0;
    d += STATE_SCALARS;
    memcpy(s->U, d, sizeof(double) * 2 * e->cfg.nu); d += 2 * e->cfg.nu;
    memcpy(s->mean, d, sizeof(double) * e->cfg.nx); d += e->cfg.nx;
    memcpy(s->PL, d, sizeof(double) * e->cfg.nx * e->cfg.nx); d += (size_t)e->cfg.nx * e->cfg.nx;
    memcpy(s->par, d, sizeof(double) * par_len(e)); d += par_len(e);
    for (size_t i = 0; i < par_len(e); i++) s->par_set[i] = d[i] != 0.0;
    d += par_len(e);
    memcpy(s->out, d, sizeof(double) * out_len(e));
    free(p);
    return EST_OK;
}

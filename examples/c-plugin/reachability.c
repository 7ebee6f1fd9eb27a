/*
 * reachability.c: a Pointing-VLA executor plugin in plain C.
 *
 * A planner without motion (executor ABI version 2): on step 0 it answers
 * `done` with no commands when the `pick` and `place` targets both lie
 * inside a workspace sphere, and `done` with a `planning` failure
 * otherwise. Its config
 * is {"center": [x, y, z], "radius": r} (robot frame, metres), parsed here
 * with a small strict JSON reader so that the plugin needs nothing but libc.
 *
 * Build:  cc -std=c11 -O2 -shared -fPIC -I crates/execution/include \
 *            examples/c-plugin/reachability.c -o libreachability.so -lm
 * Check:  pvla plugin check libreachability.so \
 *            --config '{"center": [0.3, 0.0, 0.1], "radius": 0.5}'
 *
 * Every string this plugin returns is malloc'd and released by
 * reachability_free_string, which the host calls through the vtable.
 * There is no global mutable state, so distinct handles may be used from
 * different threads at the same time.
 */
#define _POSIX_C_SOURCE 200809L

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "pvla_executor.h"
#include "host_string.h"

typedef struct Reachability {
    double center[3]; /* robot frame, metres */
    double radius;    /* metres, > 0 */
} Reachability;

/* ---- A strict reader for the config object ------------------------------ */

typedef struct Reader {
    const char *text; /* the whole config, for offsets in messages */
    const char *at;   /* the next character to read */
    char error[200];  /* set when a read fails */
} Reader;

static void skip_space(Reader *r) {
    while (*r->at == ' ' || *r->at == '\t' || *r->at == '\n' || *r->at == '\r') {
        r->at++;
    }
}

static int reader_fail(Reader *r, const char *what) {
    snprintf(r->error, sizeof r->error, "%s at offset %ld", what, (long)(r->at - r->text));
    return 0;
}

static int expect_char(Reader *r, char c, const char *what) {
    skip_space(r);
    if (*r->at != c) {
        return reader_fail(r, what);
    }
    r->at++;
    return 1;
}

static int is_digit(char c) { return c >= '0' && c <= '9'; }

/* A JSON number, by the JSON grammar (strtod alone would also take "nan",
 * "inf", hex floats and leading '+'), that must be finite as a double. */
static int read_number(Reader *r, double *out) {
    skip_space(r);
    const char *start = r->at;
    const char *p = start;
    if (*p == '-') {
        p++;
    }
    if (*p == '0') {
        p++;
    } else if (is_digit(*p)) {
        while (is_digit(*p)) p++;
    } else {
        return reader_fail(r, "expected a number");
    }
    if (*p == '.') {
        p++;
        if (!is_digit(*p)) {
            r->at = p;
            return reader_fail(r, "expected a digit after the decimal point");
        }
        while (is_digit(*p)) p++;
    }
    if (*p == 'e' || *p == 'E') {
        p++;
        if (*p == '+' || *p == '-') p++;
        if (!is_digit(*p)) {
            r->at = p;
            return reader_fail(r, "expected a digit in the exponent");
        }
        while (is_digit(*p)) p++;
    }
    char digits[64];
    size_t length = (size_t)(p - start);
    if (length >= sizeof digits) {
        return reader_fail(r, "number too long");
    }
    memcpy(digits, start, length);
    digits[length] = '\0';
    double value = strtod(digits, NULL);
    if (!isfinite(value)) {
        return reader_fail(r, "number out of the range of a double");
    }
    *out = value;
    r->at = p;
    return 1;
}

/* An object key made of plain characters; escapes are refused, since no
 * key this plugin knows needs one. */
static int read_key(Reader *r, char *key, size_t capacity) {
    if (!expect_char(r, '"', "expected a key string")) {
        return 0;
    }
    size_t length = 0;
    while (*r->at != '"') {
        if (*r->at == '\0') {
            return reader_fail(r, "unterminated key string");
        }
        if (*r->at == '\\' || (unsigned char)*r->at < 0x20 || length + 1 >= capacity) {
            return reader_fail(r, "unknown key");
        }
        key[length++] = *r->at++;
    }
    key[length] = '\0';
    r->at++;
    return 1;
}

/* Parses {"center": [x, y, z], "radius": r}; on failure writes the reason
 * to `error`. Unknown, duplicate and missing keys are errors. */
static int parse_config(const char *text, Reachability *config, char *error, size_t capacity) {
    Reader r = {text, text, {0}};
    int have_center = 0, have_radius = 0;
    char key[32];
    if (!expect_char(&r, '{', "expected a JSON object")) {
        goto failed;
    }
    skip_space(&r);
    if (*r.at == '}') {
        r.at++;
    } else {
        for (;;) {
            const char *key_start = r.at;
            if (!read_key(&r, key, sizeof key) || !expect_char(&r, ':', "expected ':' after a key")) {
                goto failed;
            }
            if (strcmp(key, "center") == 0 && !have_center) {
                if (!expect_char(&r, '[', "expected '[' to open `center`")) goto failed;
                for (int i = 0; i < 3; i++) {
                    if (i > 0 && !expect_char(&r, ',', "expected 3 numbers in `center`")) goto failed;
                    if (!read_number(&r, &config->center[i])) goto failed;
                }
                if (!expect_char(&r, ']', "expected ']' after 3 numbers in `center`")) goto failed;
                have_center = 1;
            } else if (strcmp(key, "radius") == 0 && !have_radius) {
                if (!read_number(&r, &config->radius)) goto failed;
                have_radius = 1;
            } else {
                r.at = key_start;
                skip_space(&r);
                snprintf(r.error, sizeof r.error, "%s key `%s` at offset %ld (known: center, radius)",
                         (strcmp(key, "center") == 0 || strcmp(key, "radius") == 0) ? "duplicate"
                                                                                     : "unknown",
                         key, (long)(r.at - r.text));
                goto failed;
            }
            skip_space(&r);
            if (*r.at == ',') {
                r.at++;
                continue;
            }
            if (!expect_char(&r, '}', "expected ',' or '}'")) goto failed;
            break;
        }
    }
    skip_space(&r);
    if (*r.at != '\0') {
        reader_fail(&r, "unexpected text after the object");
        goto failed;
    }
    if (!have_center || !have_radius) {
        snprintf(error, capacity, "config %s is missing `%s` (expected {\"center\": [x, y, z], \"radius\": r})",
                 text, have_center ? "radius" : "center");
        return 0;
    }
    if (!(config->radius > 0.0)) {
        snprintf(error, capacity, "config `radius` is %g, must be > 0", config->radius);
        return 0;
    }
    return 1;
failed:
    snprintf(error, capacity, "config: %s in %.80s", r.error, text);
    return 0;
}

/* ---- The vtable --------------------------------------------------------- */

static int32_t reachability_create(const char *config_json, void **executor_out, char **error_out) {
    if (error_out == NULL) {
        return PVLA_STATUS_INVALID_CONFIG;
    }
    if (config_json == NULL || executor_out == NULL) {
        *error_out = format_string("create called with a NULL %s", config_json == NULL ? "config" : "handle pointer");
        return PVLA_STATUS_INVALID_CONFIG;
    }
    /* The config is parsed straight into the handle, which is freed again
     * when the config is refused: no handle leaves with a half-read config. */
    Reachability *executor = malloc(sizeof *executor);
    if (executor == NULL) {
        *error_out = format_string("out of memory");
        return PVLA_STATUS_INTERNAL;
    }
    char error[400];
    if (!parse_config(config_json, executor, error, sizeof error)) {
        free(executor);
        *error_out = format_string("%s", error);
        return PVLA_STATUS_INVALID_CONFIG;
    }
    *executor_out = executor;
    return PVLA_STATUS_OK;
}

static int32_t reachability_describe(void *executor, char **out) {
    (void)executor;
    *out = format_string(
        "{\"name\":\"reachability-c\",\"version\":\"0.1.0\",\"schema_version\":2,\"kind\":\"planner\","
        "\"slots\":[{\"slot\":\"pick\",\"kind\":\"point\"},{\"slot\":\"place\",\"kind\":\"point\"}],"
        "\"commands\":[],\"capabilities\":[]}");
    return PVLA_STATUS_OK;
}

static int32_t reachability_reset(void *executor, const char *episode_json, char **out) {
    (void)executor;
    if (episode_json == NULL || episode_json[strspn(episode_json, " \t\r\n")] != '{') {
        *out = format_string("episode_json is not a JSON object");
        return PVLA_STATUS_INVALID_REQUEST;
    }
    /* Nothing carries over between episodes. */
    *out = format_string("{}");
    return PVLA_STATUS_OK;
}

static double seconds_now(void) {
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    return (double)now.tv_sec + (double)now.tv_nsec * 1e-9;
}

/* NULL when every number of the target is usable, else the refusal. */
static char *refuse_target(const PvlaSlotTarget *t) {
    for (int i = 0; i < 3; i++) {
        if (!isfinite(t->position[i])) {
            return format_string("slot `%s` position[%d] is %g", t->slot, i, t->position[i]);
        }
    }
    for (int i = 0; i < 2; i++) {
        if (!isfinite(t->image_point[i]) || t->image_point[i] < 0.0 || t->image_point[i] > 1.0) {
            return format_string("slot `%s` image_point[%d] is %g, must be in [0, 1]", t->slot, i, t->image_point[i]);
        }
    }
    if (t->has_orientation > 1) {
        return format_string("slot `%s` has_orientation is %u, must be 0 or 1", t->slot, t->has_orientation);
    }
    for (int i = 0; t->has_orientation && i < 4; i++) {
        if (!isfinite(t->orientation_xyzw[i])) {
            return format_string("slot `%s` orientation_xyzw[%d] is %g", t->slot, i, t->orientation_xyzw[i]);
        }
    }
    if (t->kind > PVLA_KIND_TRAJECTORY) {
        return format_string("slot `%s` has unknown kind code %u", t->slot, t->kind);
    }
    if (t->heatmap == NULL && (t->heatmap_height != 0 || t->heatmap_width != 0)) {
        return format_string("slot `%s` heatmap is NULL but %zux%zu", t->slot, t->heatmap_height, t->heatmap_width);
    }
    for (size_t i = 0; t->heatmap != NULL && i < t->heatmap_height * t->heatmap_width; i++) {
        if (!isfinite(t->heatmap[i])) {
            return format_string("slot `%s` heatmap value %zu is %g", t->slot, i, (double)t->heatmap[i]);
        }
    }
    if (t->trajectory == NULL && t->trajectory_len != 0) {
        return format_string("slot `%s` trajectory is NULL but has %zu waypoints", t->slot, t->trajectory_len);
    }
    for (size_t i = 0; t->trajectory != NULL && i < 2 * t->trajectory_len; i++) {
        if (!isfinite(t->trajectory[i])) {
            return format_string("slot `%s` trajectory[%zu][%zu] is %g", t->slot, i / 2, i % 2, t->trajectory[i]);
        }
    }
    if (t->has_grasp > 1) {
        return format_string("slot `%s` has_grasp is %u, must be 0 or 1", t->slot, t->has_grasp);
    }
    if (t->has_grasp) {
        const PvlaGraspPose *g = &t->grasp;
        const double fields[] = {g->position[0],  g->position[1],     g->position[2], g->closing_axis[0],
                                 g->closing_axis[1], g->closing_axis[2], g->yaw,      g->object_width_m,
                                 g->opening_m,    g->support_z,       g->surface_z};
        for (size_t i = 0; i < sizeof fields / sizeof fields[0]; i++) {
            if (!isfinite(fields[i])) {
                return format_string("slot `%s` grasp field %zu is %g", t->slot, i, fields[i]);
            }
        }
    }
    return NULL;
}

static int32_t reachability_execute(void *executor, const PvlaExecuteRequest *request, char **out) {
    const Reachability *config = executor;
    double started = seconds_now();
    if (request == NULL || (request->targets == NULL && request->target_count != 0)) {
        *out = format_string("the request or its targets is NULL");
        return PVLA_STATUS_INVALID_REQUEST;
    }
    /* The pick and place targets, each required exactly once. */
    const PvlaSlotTarget *slots[2] = {NULL, NULL};
    const char *names[2] = {"pick", "place"};
    for (size_t i = 0; i < request->target_count; i++) {
        const PvlaSlotTarget *t = &request->targets[i];
        if (t->slot == NULL) {
            *out = format_string("target %zu has a NULL slot name", i);
            return PVLA_STATUS_INVALID_REQUEST;
        }
        int which = strcmp(t->slot, "pick") == 0 ? 0 : strcmp(t->slot, "place") == 0 ? 1 : -1;
        if (which < 0 || slots[which] != NULL) {
            *out = format_string("%s slot `%.64s` (this executor consumes pick and place, once each)",
                                 which < 0 ? "unknown" : "duplicate", t->slot);
            return PVLA_STATUS_INVALID_REQUEST;
        }
        char *refusal = refuse_target(t);
        if (refusal != NULL) {
            *out = refusal;
            return PVLA_STATUS_INVALID_REQUEST;
        }
        slots[which] = t;
    }
    for (int k = 0; k < 2; k++) {
        if (slots[k] == NULL) {
            *out = format_string("the request has no `%s` target", names[k]);
            return PVLA_STATUS_INVALID_REQUEST;
        }
    }
    for (int k = 0; k < 2; k++) {
        const double *p = slots[k]->position;
        double dx = p[0] - config->center[0], dy = p[1] - config->center[1], dz = p[2] - config->center[2];
        double distance = sqrt(dx * dx + dy * dy + dz * dz);
        if (distance > config->radius) {
            *out = format_string(
                "{\"commands\":[],\"done\":true,\"failure\":{\"stage\":\"planning\",\"reason\":"
                "\"%s target (%.4f, %.4f, %.4f) is %.4f m from the workspace centre, beyond its radius %.4f m\"},"
                "\"timings\":{\"planning_s\":%.9f,\"execution_s\":0}}",
                names[k], p[0], p[1], p[2], distance, config->radius, seconds_now() - started);
            return PVLA_STATUS_OK;
        }
    }
    /* Reachable: nothing to move, so done without commands. */
    *out = format_string("{\"commands\":[],\"done\":true,\"timings\":{\"planning_s\":%.9f,\"execution_s\":0}}",
                         seconds_now() - started);
    return PVLA_STATUS_OK;
}

static void reachability_destroy(void *executor) { free(executor); }

static void reachability_free_string(char *s) { free(s); }

static const PvlaExecutorVtable VTABLE = {
    reachability_create,  reachability_describe, reachability_reset,
    reachability_execute, reachability_destroy,  reachability_free_string,
};

uint32_t pvla_executor_abi_version(void) { return PVLA_EXECUTOR_ABI_VERSION; }

const PvlaExecutorVtable *pvla_executor_vtable(void) { return &VTABLE; }

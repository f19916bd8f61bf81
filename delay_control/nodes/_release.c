/* The delay relay's release (nodes/release.py): held messages published at their time from a thread
 * of its own that never takes Python's GIL.
 *
 * A Python release thread must win the GIL from the executor's thread for every message; while
 * that thread runs the loop's callbacks the release waits, and each hand-over stalls the callbacks
 * in turn.  Here the thread sleeps to each release time and publishes the serialized message with
 * rcl itself: the caller hands over the address of ``rcl_publish_serialized_message`` and of the
 * ``rcl_publisher_t`` (rclpy's ``Publisher.handle.pointer``), so nothing of ROS is compiled in.
 *
 * No Python API (loaded with ctypes).  The messages are released in the order they were put, each
 * at its due time (CLOCK_REALTIME, ns, as Python's time.time_ns); what each release took is kept
 * for the node's diagnostics until drained.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <pthread.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

/* rcutils_uint8_array_t (rcl_serialized_message_t), as rcutils declares it */
typedef struct {
    void *allocate, *deallocate, *reallocate, *zero_allocate, *state;
} dc_allocator;
typedef struct {
    uint8_t *buffer;
    size_t buffer_length;
    size_t buffer_capacity;
    dc_allocator allocator;
} dc_serialized;
typedef int (*dc_publish_fn)(const void *publisher, const dc_serialized *message, void *allocation);

typedef struct {
    int64_t due, arrival, delay;
    size_t len, cap;
    uint8_t *data;
} dc_slot;

typedef struct {
    int64_t held, error;
} dc_outcome;

typedef struct {
    pthread_mutex_t mu;
    pthread_cond_t cv;
    pthread_t thread;
    int started;
    dc_publish_fn publish;
    const void *publisher;
    dc_slot *slots; /* a ring: head, count */
    size_t size, head, count;
    dc_outcome *done; /* a ring of outcomes not yet drained */
    size_t done_size, done_head, done_count;
    int64_t released, failed, lost;
    int stop, halted, busy;
} dc_release;

static int64_t now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

static void *release_loop(void *arg) {
    dc_release *r = arg;
    pthread_mutex_lock(&r->mu);
    while (!r->stop) {
        if (r->halted || r->count == 0) {
            pthread_cond_wait(&r->cv, &r->mu);
            continue;
        }
        dc_slot *s = &r->slots[r->head];
        if (s->due > now_ns()) {
            struct timespec until = {(time_t)(s->due / 1000000000), (long)(s->due % 1000000000)};
            pthread_cond_timedwait(&r->cv, &r->mu, &until);
            continue;
        }
        /* the head is not touched by put (it writes behind the tail), so publish without the lock */
        r->busy = 1;
        pthread_mutex_unlock(&r->mu);
        dc_serialized msg = {s->data, s->len, s->cap, {0}};
        int rc = r->publish(r->publisher, &msg, NULL);
        int64_t held = now_ns() - s->arrival;
        pthread_mutex_lock(&r->mu);
        r->busy = 0;
        r->head = (r->head + 1) % r->size;
        r->count--;
        if (rc != 0) {
            r->failed++;
        } else {
            r->released++;
            if (r->done_count == r->done_size) {
                r->done_head = (r->done_head + 1) % r->done_size; /* the oldest outcome is dropped */
                r->done_count--;
                r->lost++;
            }
            r->done[(r->done_head + r->done_count) % r->done_size] = (dc_outcome){held, held - s->delay};
            r->done_count++;
        }
        pthread_cond_broadcast(&r->cv); /* a halt waits for the publication to end */
    }
    pthread_mutex_unlock(&r->mu);
    return NULL;
}

/* A release publishing with ``publish(publisher, message, NULL)``; NULL if it cannot be made. */
dc_release *dc_release_new(void *publish, const void *publisher, size_t size, size_t outcomes) {
    dc_release *r = calloc(1, sizeof *r);
    if (!r) return NULL;
    r->publish = (dc_publish_fn)publish;
    r->publisher = publisher;
    r->size = size ? size : 1;
    r->done_size = outcomes ? outcomes : 1;
    r->slots = calloc(r->size, sizeof *r->slots);
    r->done = calloc(r->done_size, sizeof *r->done);
    if (!r->slots || !r->done || pthread_mutex_init(&r->mu, NULL) || pthread_cond_init(&r->cv, NULL)) {
        free(r->slots);
        free(r->done);
        free(r);
        return NULL;
    }
    if (pthread_create(&r->thread, NULL, release_loop, r)) {
        pthread_cond_destroy(&r->cv);
        pthread_mutex_destroy(&r->mu);
        free(r->slots);
        free(r->done);
        free(r);
        return NULL;
    }
    pthread_setname_np(r->thread, "dc_loop_release"); /* realtime.LOOP_THREAD_PREFIX: not batched */
    r->started = 1;
    return r;
}

/* Hold ``data`` until ``due``: 0, or -1 when ``capacity`` messages are held, -2 out of memory, -3 halted. */
int dc_release_put(dc_release *r, int64_t due, int64_t arrival, int64_t delay, const uint8_t *data, size_t len,
                   size_t capacity) {
    int out = 0;
    pthread_mutex_lock(&r->mu);
    if (r->halted) {
        out = -3;
    } else if (r->count >= capacity) {
        out = -1;
    } else {
        if (r->count == r->size) { /* grow the ring, its messages in order from 0 */
            size_t size = r->size * 2;
            dc_slot *slots = calloc(size, sizeof *slots);
            if (!slots) {
                pthread_mutex_unlock(&r->mu);
                return -2;
            }
            /* not while the head is being published: it moves */
            while (r->busy) pthread_cond_wait(&r->cv, &r->mu);
            for (size_t i = 0; i < r->size; i++) slots[i] = r->slots[(r->head + i) % r->size];
            free(r->slots);
            r->slots = slots;
            r->head = 0;
            r->size = size;
        }
        dc_slot *s = &r->slots[(r->head + r->count) % r->size];
        if (s->cap < len) {
            uint8_t *buf = realloc(s->data, len);
            if (!buf) {
                pthread_mutex_unlock(&r->mu);
                return -2;
            }
            s->data = buf;
            s->cap = len;
        }
        memcpy(s->data, data, len);
        s->len = len;
        s->due = due;
        s->arrival = arrival;
        s->delay = delay;
        r->count++;
        if (r->count == 1) pthread_cond_broadcast(&r->cv); /* a new head: the thread sleeps until it */
    }
    pthread_mutex_unlock(&r->mu);
    return out;
}

/* Copy up to ``max`` outcomes (hold time, hold time minus delay; ns) out, oldest first; return how many.
 * ``totals``: released, refused by rcl, held now, outcomes dropped undrained (counts since the start). */
size_t dc_release_drain(dc_release *r, int64_t *held, int64_t *error, size_t max, int64_t *totals) {
    pthread_mutex_lock(&r->mu);
    size_t n = r->done_count < max ? r->done_count : max;
    for (size_t i = 0; i < n; i++) {
        dc_outcome o = r->done[(r->done_head + i) % r->done_size];
        held[i] = o.held;
        error[i] = o.error;
    }
    r->done_head = (r->done_head + n) % r->done_size;
    r->done_count -= n;
    totals[0] = r->released;
    totals[1] = r->failed;
    totals[2] = (int64_t)r->count;
    totals[3] = r->lost;
    pthread_mutex_unlock(&r->mu);
    return n;
}

/* Publish nothing more, for good; returns once no publication is under way. */
void dc_release_halt(dc_release *r) {
    pthread_mutex_lock(&r->mu);
    r->halted = 1;
    while (r->busy) pthread_cond_wait(&r->cv, &r->mu);
    pthread_cond_broadcast(&r->cv);
    pthread_mutex_unlock(&r->mu);
}

/* Halt, end the thread and free everything (before the publisher is destroyed). */
void dc_release_free(dc_release *r) {
    if (!r) return;
    pthread_mutex_lock(&r->mu);
    r->halted = 1;
    r->stop = 1;
    pthread_cond_broadcast(&r->cv);
    pthread_mutex_unlock(&r->mu);
    if (r->started) pthread_join(r->thread, NULL);
    for (size_t i = 0; i < r->size; i++) free(r->slots[i].data);
    free(r->slots);
    free(r->done);
    pthread_cond_destroy(&r->cv);
    pthread_mutex_destroy(&r->mu);
    free(r);
}

/*
 * Locations: the resource folder from the host's resource location (an FMI 2 URI or an
 * FMI 3 path), the file URI of a path for an FMI 2 plant, and the hexadecimal digits of
 * percent escapes.
 */
#define _GNU_SOURCE
#include "location.h"
#include <ctype.h>
#include <stdio.h>
#include <string.h>
#include <strings.h>
#include <unistd.h>

int est_hex_digit(char ch) {
    return ch >= '0' && ch <= '9' ? ch - '0' : ch >= 'a' && ch <= 'f' ? ch - 'a' + 10
         : ch >= 'A' && ch <= 'F' ? ch - 'A' + 10 : -1;
}

/* The file URI (RFC 8089) of the absolute path `path` into out (cap bytes): file:// and the
 * path with every byte outside RFC 3986's unreserved characters (A-Z a-z 0-9 - . _ ~) and '/'
 * percent-encoded (RFC 3986 section 2.1), so a space, '%', '#' or a UTF-8 byte stays the
 * path's and /a b becomes file:///a%20b; 0, else 1 (it does not fit). */
int est_file_uri(const char *path, char *out, size_t cap) {
    static const char hex[] = "0123456789ABCDEF";
    const unsigned char *p;
    size_t k = 7;
    if (cap <= k) return 1;
    memcpy(out, "file://", k);
    for (p = (const unsigned char *)path; *p; p++) {
        const int keep = (*p >= 'A' && *p <= 'Z') || (*p >= 'a' && *p <= 'z')
                      || (*p >= '0' && *p <= '9') || *p == '-' || *p == '.' || *p == '_'
                      || *p == '~' || *p == '/';
        if (k + (keep ? 1 : 3) >= cap) return 1;
        if (keep) {
            out[k++] = (char)*p;
        } else {
            out[k++] = '%';
            out[k++] = hex[*p >> 4];
            out[k++] = hex[*p & 15];
        }
    }
    out[k] = 0;
    return 0;
}

/* A location in a message: itself, or where it is longer than SHOWN characters (a folder may
 * take 4095, more than one message holds) its first SHOWN and then `tail` (its length), so
 * the reason after it stays in the message. Three printf arguments for "%.*s%s". */
#define SHOWN 256
#define SHOWN_ARGS(s) (int)(strlen(s) > SHOWN ? SHOWN : strlen(s)), (s), tail

/* The resource folder from the host's resource location into out (cap bytes, trailing '/'
 * removed); 0, else logged. FMI 3 gives a path, taken as it is. FMI 2 gives a URI (RFC 3986,
 * RFC 8089): a local file URI, file:///path, file:/path or file://localhost/path (scheme and
 * host in any case), with its percent escapes decoded; another scheme, another host, a
 * relative path, a query or fragment, or a malformed escape is refused naming the URI. A
 * location without a scheme is taken as a path (some FMI 2 importers pass one). */
int est_resource_root(est_logger *lg, const char *loc, int is_uri, char *out, size_t cap) {
    const char *p = loc, *q;
    size_t k = 0;
    int decode = 0;
    char tail[48] = "";
    if (strlen(loc) > SHOWN) snprintf(tail, sizeof tail, "... (%zu characters)", strlen(loc));
    if (is_uri) {
        for (q = loc; isalnum((unsigned char)*q) || *q == '+' || *q == '-' || *q == '.'; q++) {}
        if (*q == ':' && q > loc && isalpha((unsigned char)loc[0])) {   /* a scheme */
            if (q - loc != 4 || strncasecmp(loc, "file", 4)) {
                est_log(lg, EST_ERROR, "instantiate: the resource location %.*s%s is a %.*s: "
                        "URI: only local file URIs (file:///path, file:/path, "
                        "file://localhost/path) are supported", SHOWN_ARGS(loc),
                        (int)(q - loc > 64 ? 64 : q - loc), loc);
                return 1;
            }
            p = q + 1;
            if (!strncmp(p, "//", 2)) {   /* an authority: empty or localhost */
                const char *host = p + 2, *end = strchr(host, '/');
                size_t n = end ? (size_t)(end - host) : strlen(host);
                if (n && !(n == 9 && !strncasecmp(host, "localhost", 9))) {
                    est_log(lg, EST_ERROR, "instantiate: the resource location %.*s%s names "
                            "the host %.*s%s: only local file URIs (file:///path, file:/path, "
                            "file://localhost/path) are supported", SHOWN_ARGS(loc),
                            (int)(n > 64 ? 64 : n), host, n > 64 ? "..." : "");
                    return 1;
                }
                p = host + n;
            }
            if (*p != '/' || strpbrk(p, "?#")) {
                est_log(lg, EST_ERROR, "instantiate: the resource location %.*s%s is not a "
                        "local file URI of an absolute path without query or fragment "
                        "(file:///path, file:/path, file://localhost/path)", SHOWN_ARGS(loc));
                return 1;
            }
            decode = 1;
        }
    }
    for (; *p; p++) {
        char ch = *p;
        if (decode && ch == '%') {
            const int hi = est_hex_digit(p[1]), lo = hi < 0 ? -1 : est_hex_digit(p[2]);
            if (lo < 0 || (hi == 0 && lo == 0)) {
                est_log(lg, EST_ERROR, "instantiate: the resource location %.*s%s holds %.3s, "
                        "which is not a percent escape of a character (%%XX, XX hexadecimal, "
                        "not 00)", SHOWN_ARGS(loc), p);
                return 1;
            }
            ch = (char)(hi * 16 + lo);
            p += 2;
        }
        if (k + 1 >= cap) {
            est_log(lg, EST_ERROR, "instantiate: the resource location %.*s%s is longer than "
                    "%zu characters", SHOWN_ARGS(loc), cap - 1);
            return 1;
        }
        out[k++] = ch;
    }
    out[k] = 0;
    while (k > 1 && out[k - 1] == '/') out[--k] = 0;
    if (out[0] != '/') {   /* a relative path (a location without a scheme): from the cwd */
        char cwd[4096];
        const size_t n = getcwd(cwd, sizeof cwd) ? strlen(cwd) : 0;
        if (!n || n + 1 + k + 1 > cap) {
            est_log(lg, EST_ERROR, "instantiate: the resource location %.*s%s is relative and "
                    "the current folder cannot be prefixed to it", SHOWN_ARGS(loc));
            return 1;
        }
        memmove(out + n + 1, out, k + 1);
        memcpy(out, cwd, n);
        out[n] = '/';
    }
    return 0;
}

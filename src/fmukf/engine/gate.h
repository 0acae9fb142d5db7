/* A row's measured set, its R block and the innovation gates (gate.c). */
#ifndef FMUKF_ENGINE_GATE_H
#define FMUKF_ENGINE_GATE_H

/* idx: the indices of the measured outputs (mask[i] != 0); their count returned */
int fe_measured(int ny, const int *mask, int *idx);
/* Rm (mm x mm): R's block over idx, or diag(r[idx]) when r is given */
void fe_R_block(int ny, int mm, const int *idx, const double *R, const double *r,
                double *Rm);
/* S_ii from the lower factor Ls (mm x mm) of S */
double fe_row_sq(int mm, const double *Ls, int i);
/* the joint gate: flag (mm) set for the elements to skip, 1 when the test failed */
int fe_joint_reject(int ny, int mm, const int *idx, const double *y, const double *z,
                    const double *Ls, const double *gate, double *flag);
/* the element gate: flag (mm) set for the elements to skip, their count returned */
int fe_element_reject(int mm, const int *idx, const double *y, const double *z,
                      const double *Ls, const double *gate, double *flag);

int fe_gate_follow(int mm, const int *idx, double *flag, int *run, unsigned char *off,
                   int limit, int *lost);

#endif
